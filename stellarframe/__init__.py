"""stellarframe: simulate what stellar and terrain cameras see, then measure and adjust it.

The Python API is at the package root (pipeline/api.py, docs/tutorial.py)::

    import stellarframe as sf
    scene = sf.load_scene("scenes/qian-stellar.toml")
    frame = sf.render_frame(scene)                # StarRender: adu, truth, forward model
    m = sf.solve_frame(frame.adu, scene)          # measured, identified, adjusted: no truth
    m.solution.sigma_arcsec

``load_scene``, ``render_frame``, ``measure_frame``, ``solve_frame``, ``simulate``, ``run``, ``campaign``, ``solve``,
``solve_many``, ``mission``, ``precision``. The subpackages live in the repository's top-level folders
(docs/architecture.md "Layout"): ``stellarframe.scenes``, ``.render``, ``.measure``, ``.adjust``, ``.pipeline``.
"""

__version__ = "0.1.0"
__all__ = ["__version__", "load_scene", "render_frame", "measure_frame", "solve_frame", "simulate", "run", "campaign", "solve",
           "solve_many", "mission", "precision"]


def __getattr__(name: str):
    # the API's functions load on first use, so that ``import stellarframe`` stays light (their names differ
    # from the subpackages': importing stellarframe.render binds ``render`` on the package to the module)
    if name in __all__[1:]:
        from stellarframe.pipeline import api

        return getattr(api, name)
    raise AttributeError(f"module 'stellarframe' has no attribute {name!r}")

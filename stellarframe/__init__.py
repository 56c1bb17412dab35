"""stellarframe: simulate what stellar and terrain cameras see, then measure and adjust it.

The subpackages live in the repository's top-level folders (docs/architecture.md "Layout"):
``stellarframe.scenes`` (scene model, catalog, analytic forward model), ``stellarframe.render``,
``stellarframe.measure``, ``stellarframe.adjust`` and ``stellarframe.pipeline``.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]

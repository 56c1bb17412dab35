"""docs/tutorial.py runs (the Python API at the package root, end to end) and its numbers make sense."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: a frame's dec error within this many of its stated sigmas (0.006 % false alarms)
Z_MAX = 4.0


@pytest.mark.slow
def test_the_tutorial_runs(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("tutorial", ROOT / "docs" / "tutorial.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--out", str(tmp_path / "t"), "--small"])
    assert out["n_stars"] >= 20 and abs(out["dec_error_sigma"]) < Z_MAX
    assert out["plot"].stat().st_size > 5000
    assert "stars adjusted" in capsys.readouterr().out


def test_the_api_is_at_the_package_root():
    import stellarframe as sf

    for name in sf.__all__[1:]:
        fn = getattr(sf, name)
        assert callable(fn) and fn.__doc__, name
        assert "Returns" in fn.__doc__ or name == "solve_many", name  # numpydoc (solve_many's is one line)
    import stellarframe.render  # noqa: F401  (a subpackage: the API's names stay callable beside it)
    assert callable(sf.render_frame) and callable(sf.measure_frame)
    with pytest.raises(AttributeError):
        sf.no_such_function  # noqa: B018

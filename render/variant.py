"""Choosing and setting the Mitsuba / Dr.Jit variant (docs/conventions.md "Scale").

``auto``: ``cuda_ad_mono`` when a CUDA GPU works, else ``llvm_ad_mono`` when a libLLVM >= 19 loads
(Debian 12's default libLLVM 14/15 crash inside Dr.Jit with "Cannot select ... fminimum"), else
``scalar_rgb`` with a one-line warning (the pip wheel has no ``scalar_mono``). The library is
found through ``DRJIT_LIBLLVM_PATH`` or the usual Debian locations and exported before Dr.Jit
loads it. Luminance ("mono") variants are used: star images are single-channel.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import sys

__all__ = ["find_libllvm", "choose_variant", "use_variant", "use_vector_variant", "VariantError"]



class VariantError(ValueError):
    """The requested variant does not exist or cannot run here."""


def find_libllvm(min_major: int = 19) -> str | None:
    """Path of a libLLVM shared library with major version >= ``min_major``, or None."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    cands = [env] if env else []
    for base in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
                 *sorted(glob.glob("/usr/lib/llvm-*/lib"), reverse=True)):
        cands += sorted(glob.glob(f"{base}/libLLVM*.so*"), reverse=True)
    for c in cands:
        if not c or not os.path.isfile(c):
            continue
        m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(c))
        if m is None:
            m = re.search(r"llvm-(\d+)", c)
        if m and int(m.group(1)) >= min_major:
            return c
    return None


def _cuda_works() -> bool:
    if shutil.which("nvidia-smi") is None and not os.path.exists("/dev/nvidia0"):
        return False
    try:
        import drjit as dr

        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # no driver, no device: not an error, just not this backend
        return False


def choose_variant(requested: str = "auto") -> str:
    """The variant to use for ``requested`` ("auto" or a Mitsuba variant name)."""
    import mitsuba as mi

    available = mi.variants()
    if requested != "auto":
        if requested not in available:
            raise VariantError(f"Mitsuba variant {requested!r} is not available; this build has: " + ", ".join(available))
        if requested.startswith("llvm") and find_libllvm() is None:
            raise VariantError(f"variant {requested!r} needs libLLVM >= 19 (apt-get install libllvm19)")
        return requested
    if "cuda_ad_mono" in available and _cuda_works():
        return "cuda_ad_mono"
    if "llvm_ad_mono" in available and find_libllvm() is not None:
        return "llvm_ad_mono"
    print("stellarframe: warning: no CUDA GPU and no libLLVM >= 19: Mitsuba runs scalar_rgb (slow)",
          file=sys.stderr)
    return "scalar_rgb"


def use_variant(requested: str = "auto", threads: int = 0) -> str:
    """Choose, export libLLVM, set the variant and Dr.Jit's thread count; returns the variant.

    Mitsuba's current variant is the only state: once a vectorised variant is set, "auto" keeps it
    (no second probe of the GPU or of libLLVM).
    """
    mi_loaded = sys.modules.get("mitsuba")
    current = mi_loaded.variant() if mi_loaded is not None else None
    if current is not None and (requested == current or (requested == "auto" and not current.startswith("scalar"))):
        if threads > 0 and current.startswith("llvm"):
            import drjit as dr

            dr.set_thread_count(threads)
        return current
    lib = find_libllvm()
    if lib and "DRJIT_LIBLLVM_PATH" not in os.environ:
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    import drjit as dr
    import mitsuba as mi

    variant = choose_variant(requested)
    if mi.variant() != variant:
        mi.set_variant(variant)
    if threads > 0 and variant.startswith("llvm"):
        dr.set_thread_count(threads)
    return variant


def use_vector_variant(scene, hint: str = "") -> str:
    """:func:`use_variant` for the scene's ``[render]`` settings, refusing scalar variants: the
    stellarframe sensors and integrator are vectorised Dr.Jit code, which a scalar variant would run
    once per light path in Python (hours for one frame). Errors name the scene's render.variant."""
    from stellarframe.scenes.errors import SceneError

    try:
        variant = use_variant(scene.render.variant, scene.render.threads)
    except VariantError as exc:
        raise SceneError(str(exc), file=scene.source, table="render", key="variant") from None
    if variant.startswith("scalar"):
        raise SceneError(f"the Mitsuba renderer needs a vectorised variant (llvm_ad_* or cuda_ad_*), got {variant}: "
                         f"install libLLVM >= 19 (apt-get install libllvm19){hint}", file=scene.source,
                         table="render", key="variant")
    return variant

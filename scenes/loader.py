"""TOML scene files: loading, ``--set`` overrides, validation and writing back.

Every problem raises :class:`~.errors.SceneError` naming the file, the table and the key and
saying what is expected (unknown keys get a did-you-mean).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from .errors import SceneError
from .model import REQUIRED, SCENE_KINDS, SUBTABLES, TABLE_SCENES, TABLES, Scene
from .model import REQUIRED_TABLES
from .timescales import parse_epoch_utc

__all__ = ["load_scene", "parse_scene", "apply_overrides", "parse_override", "scene_to_dict",
           "scene_to_toml", "scene_hash", "validate_scene"]


def _did_you_mean(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _describe(meta: dict) -> str:
    kind = meta["kind"]
    if kind == "floats":
        return f"a list of {meta['length']} numbers"
    if kind == "str" and meta["choices"]:
        return "one of " + ", ".join(f'"{c}"' for c in meta["choices"])
    return {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string"}[kind]


def _check_value(value: Any, meta: dict, *, file: str, table: str, key: str) -> Any:
    """Type- and range-check one value; returns it converted (int -> float, list -> tuple)."""
    def fail(msg: str):
        raise SceneError(msg, file=file, table=table, key=key)

    kind = meta["kind"]
    if kind == "bool":
        if not isinstance(value, bool):
            fail(f"expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            fail(f"expected {_describe(meta)}, got {value!r}")
        if meta["choices"] and value not in meta["choices"]:
            fail(f"{value!r} is not allowed; expected {_describe(meta)}{_did_you_mean(value, meta['choices'])}")
        return value
    if kind == "floats":
        if not isinstance(value, (list, tuple)) or len(value) != meta["length"]:
            fail(f"expected {_describe(meta)}, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                fail(f"expected {_describe(meta)} (finite numbers), got {value!r}")
            out.append(float(v))
        return tuple(out)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            fail(f"expected an integer, got {value!r}")
    else:  # float
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"expected a number, got {value!r}")
        if not math.isfinite(value):
            fail(f"expected a finite number, got {value!r}")
        value = float(value)
    bounds = []
    if meta["gt"] is not None and not value > meta["gt"]:
        bounds.append(f"> {meta['gt']}")
    if meta["ge"] is not None and not value >= meta["ge"]:
        bounds.append(f">= {meta['ge']}")
    if meta["lt"] is not None and not value < meta["lt"]:
        bounds.append(f"< {meta['lt']}")
    if meta["le"] is not None and not value <= meta["le"]:
        bounds.append(f"<= {meta['le']}")
    if bounds:
        ops = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
        allowed = " and ".join(f"{ops[o]} {meta[o]}" for o in ops if meta[o] is not None)
        fail(f"{value!r} is out of range; expected {allowed}")
    return value


def _build(cls, raw: Any, *, file: str, table: str, origins: dict | None = None):
    """Build dataclass ``cls`` from the TOML table ``raw``; ``origins`` names the source (``--set``) of
    values that did not come from ``file``, keyed by (table, key)."""
    origins = origins or {}
    if not isinstance(raw, dict):
        raise SceneError(f"expected a table, got {raw!r}", file=file, table=table)
    names = {f.name: f for f in dataclasses.fields(cls)}
    subs = {k: c for (t, k), c in SUBTABLES.items() if t == table}
    for key in raw:
        if key not in names:
            raise SceneError(f"unknown key{_did_you_mean(key, names)}; allowed keys: "
                             + ", ".join(names), file=file, table=table, key=key)
    kwargs = {}
    for name, f in names.items():
        if name in subs:
            if name in raw:
                if not isinstance(raw[name], dict):
                    raise SceneError(f"expected a table [{table}.{name}], got {raw[name]!r}", file=file,
                                     table=table, key=name)
                kwargs[name] = _build(subs[name], raw[name], file=file, table=f"{table}.{name}", origins=origins)
            continue
        meta = f.metadata
        if name not in raw:
            if f.default is REQUIRED or (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING):
                raise SceneError(f"missing key; expected {_describe(meta)}"
                                 + (f" ({meta['doc']})" if meta.get("doc") else ""),
                                 file=file, table=table, key=name)
            continue
        kwargs[name] = _check_value(raw[name], meta, file=origins.get((table, name), file), table=table, key=name)
    return cls(**kwargs)


def _validate_terrain(scene: Scene) -> None:
    """Checks of a terrain scene that span keys (DEM and texture files are checked when read)."""
    file, cam, f = scene.source, scene.camera, scene.film
    if scene.platform.kind != "orbit":
        raise SceneError('a terrain camera flies: set platform.kind = "orbit" (GOPSS eqs. 3.1-3.2)',
                         file=file, table="platform", key="kind")
    r = scene.render
    # a terrain frame is sampled pixel by pixel (render/mitsuba_frame.py _render_pixels): Mitsuba's own samplers
    # are not used there
    if r.sampler not in ("independent", "stratified"):
        raise SceneError(f'"{r.sampler}": a terrain frame is sampled pixel by pixel; expected "independent" or '
                         '"stratified"', file=file, table="render", key="sampler")
    if r.sampler == "stratified" and math.isqrt(r.spp) ** 2 != r.spp:
        raise SceneError(f"{r.spp}: the stratified sampler needs a square sample count (4, 16, 64, 256, 1024, ...)",
                         file=file, table="render", key="spp")
    w_mm = cam.width_px * cam.pixel_pitch_um * 1e-3
    h_mm = cam.height_px * cam.pixel_pitch_um * 1e-3
    if f.reseau:
        if f.reseau_pitch_mm > min(w_mm, h_mm):
            raise SceneError(f"the reseau pitch {f.reseau_pitch_mm} mm exceeds the format "
                             f"({w_mm:.1f} x {h_mm:.1f} mm); expected at most {min(w_mm, h_mm):.1f} mm",
                             file=file, table="film", key="reseau_pitch_mm")
        if 2 * f.reseau_arm_mm >= f.reseau_pitch_mm:
            raise SceneError(f"crosses of arm {f.reseau_arm_mm} mm overlap at a pitch of {f.reseau_pitch_mm} mm; "
                             "expected reseau_arm_mm < reseau_pitch_mm / 2", file=file, table="film",
                             key="reseau_arm_mm")
        if f.reseau_line_um * 1e-3 >= f.reseau_arm_mm:
            raise SceneError("the cross lines are wider than the arms are long", file=file, table="film",
                             key="reseau_line_um")
    win = scene.render.window_px
    if win is not None:
        u0, v0, ww, wh = win
        if any(v != int(v) for v in win) or ww < 1 or wh < 1 or u0 < 0 or v0 < 0 \
                or u0 + ww > cam.width_px or v0 + wh > cam.height_px:
            raise SceneError(f"window {list(win)} is not inside the {cam.width_px} x {cam.height_px} px frame; "
                             "expected whole pixels [u0, v0, width, height] with u0 + width <= width_px and "
                             "v0 + height <= height_px", file=file, table="render", key="window_px")
    if scene.render.renderer != "mitsuba":
        raise SceneError('terrain frames are rendered by Mitsuba: set render.renderer = "mitsuba"', file=file,
                         table="render", key="renderer")
    if scene.camera.distortion.tau_x or scene.camera.distortion.tau_y:
        raise SceneError("sensor tilt is not modelled for frame cameras (film lies in the focal plane)",
                         file=file, table="camera.distortion", key="tau_x")


#: the smallest Gaussian PSF sigma a stellar scene may design (px): at 0.1 px a star at a pixel's centre leaves all
#: but 1e-6 of its light in that pixel, whose centre is all a centroid can find (1e-6 um gave 3 of 109 stars and a
#: 13-sigma swing error, exit 0); 0.1-0.3 px stays allowed for undersampling and fill-factor studies
MIN_PSF_SIGMA_PX = 0.1
#: the widest PSF sigma (px) a scene may design or a measurement accept (``--psf-sigma-px``): the detection
#: filter, the fit windows and the render stamps grow with it (1e6 px ran until killed; 1e4 um on 82 um pixels
#: too); a star tracker's defocused spot is a few px
MAX_PSF_SIGMA_PX = 50.0


#: a whole-frame stellar run's peak memory per pixel (B) and its fixed part (B): measured with
#: ``/usr/bin/time -v stellarframe run scenes/qian-stellar.toml`` at 2048^2 (392 MB) and 4096^2 (1018 MB),
#: 50 B/px, taken with a margin (the frame, its noise, background and rms maps, the detection filter)
FRAME_BYTES_PER_PIXEL = 64
FRAME_BYTES_FIXED = 300e6


def check_frame_memory(scene: Scene, available_bytes: float | None = None) -> None:
    """Refuse, before any work, a stellar frame whose render and measurement cannot fit in this machine's
    available memory (``available_bytes``; default psutil's), with the size it would need."""
    cam = scene.camera
    need = FRAME_BYTES_FIXED + FRAME_BYTES_PER_PIXEL * float(cam.width_px) * float(cam.height_px)
    if available_bytes is None:
        import psutil

        available_bytes = float(psutil.virtual_memory().available)
    if need > available_bytes:
        raise SceneError(f"a {cam.width_px} x {cam.height_px} px stellar frame needs about {need / 2**30:.1f} GiB to "
                         f"render and measure; {available_bytes / 2**30:.1f} GiB is available (whole frames are not "
                         "tiled: use a smaller detector, or a terrain scene's tiled render)",
                         file=scene.source, table="camera", key="width_px")


def _validate_stellar(scene: Scene) -> None:
    file = scene.source
    if not all(0.0 <= s <= 10.0 for s in scene.attitude.prior_sigma_deg):
        raise SceneError(f"{list(scene.attitude.prior_sigma_deg)}: expected three sigmas in [0, 10] deg (tracking "
                         "identification needs an a-priori attitude within a few degrees)", file=file, table="attitude",
                         key="prior_sigma_deg")
    if not all(0.0 <= s <= 10.0 for s in scene.attitude.pointing_sigma_deg):
        raise SceneError(f"{list(scene.attitude.pointing_sigma_deg)}: expected three sigmas in [0, 10] deg (the "
                         "exposure's pointing about the scene's attitude)", file=file, table="attitude",
                         key="pointing_sigma_deg")
    if not all(abs(w) <= 10.0 for w in scene.attitude.rate_deg_s):
        raise SceneError(f"{list(scene.attitude.rate_deg_s)}: expected three angular rates within +-10 deg/s "
                         "(a star tracker's tracking range)", file=file, table="attitude", key="rate_deg_s")
    c = scene.calibration
    for key in ("sigma_pressure_hpa", "sigma_temperature_c"):
        if getattr(c, key) and not scene.effects.refraction:
            raise SceneError("the weather's error reaches the chain through the refraction correction: it needs "
                             "effects.refraction = true (a ground site)", file=file, table="calibration", key=key)
    o = scene.optics
    sigma_px = o.psf_sigma_um / scene.camera.pixel_pitch_um
    if o.psf == "gaussian" and sigma_px > MAX_PSF_SIGMA_PX:
        raise SceneError(f"{o.psf_sigma_um:g} um is {sigma_px:.3g} px of the {scene.camera.pixel_pitch_um:g} um pixels: a "
                         f"star image that wide is not a point source to centroid, and its stamps grow as its area "
                         f"(at most {MAX_PSF_SIGMA_PX:g} px, i.e. {MAX_PSF_SIGMA_PX * scene.camera.pixel_pitch_um:g} um)",
                         file=file, table="optics", key="psf_sigma_um")
    if o.psf == "gaussian" and sigma_px < MIN_PSF_SIGMA_PX:
        raise SceneError(f"{o.psf_sigma_um:g} um is {sigma_px:.3g} px of the {scene.camera.pixel_pitch_um:g} um pixels: a "
                         f"star image that small falls in one pixel and cannot be centroided (at least "
                         f"{MIN_PSF_SIGMA_PX} px, i.e. {MIN_PSF_SIGMA_PX * scene.camera.pixel_pitch_um:g} um)",
                         file=file, table="optics", key="psf_sigma_um")
    if o.psf != "airy":
        for key in ("obscuration", "defocus_waves", "field_defocus_waves"):
            if getattr(o, key) != 0:
                raise SceneError(f'{key} shapes the diffraction pattern: it needs optics.psf = "airy"', file=file,
                                 table="optics", key=key)


def validate_scene(scene: Scene) -> None:
    """Checks that span keys or tables (the per-key checks ran in :func:`parse_scene`)."""
    file = scene.source
    try:
        parse_epoch_utc(scene.scene.epoch_utc)
    except ValueError as exc:
        raise SceneError(str(exc), file=file, table="scene", key="epoch_utc") from None
    p = scene.platform
    if p.kind == "ground":
        for k in ("latitude_deg", "longitude_deg"):
            if getattr(p, k) is None:
                raise SceneError('missing key; a platform of kind "ground" needs latitude_deg and longitude_deg',
                                 file=file, table="platform", key=k)
    if p.kind == "orbit" and p.altitude_km is None and p.a_km is None:
        raise SceneError('missing key; a platform of kind "orbit" needs altitude_km (circular) or the '
                         "Keplerian elements a_km, e, i_deg, raan_deg, argp_deg, true_anomaly_deg",
                         file=file, table="platform", key="altitude_km")
    if p.kind == "orbit" and p.altitude_km is not None and p.a_km is not None:
        raise SceneError("give altitude_km or a_km, not both", file=file, table="platform", key="a_km")
    if p.velocity_km_s is not None and math.hypot(*p.velocity_km_s) >= 299_792.458:
        raise SceneError("the platform speed must be below the speed of light", file=file,
                         table="platform", key="velocity_km_s")
    terrain = scene.scene.kind == "terrain"
    if terrain:
        _validate_terrain(scene)
    else:
        _validate_stellar(scene)
    if scene.effects.refraction:
        if terrain:
            if scene.atmosphere.model != "standard":
                raise SceneError('photogrammetric refraction needs an atmosphere: set atmosphere.model = "standard"',
                                 file=file, table="effects", key="refraction")
        elif p.kind != "ground":
            raise SceneError('refraction of starlight needs a camera on the ground (platform.kind = "ground"); '
                             'a camera in orbit sees refraction only in terrain scenes (scene.kind = "terrain")',
                             file=file, table="effects", key="refraction")
        if scene.atmosphere.model != "standard":
            raise SceneError('refraction needs an atmosphere: set atmosphere.model = "standard"',
                             file=file, table="effects", key="refraction")
    cam = scene.camera
    half_w_mm = 0.5 * cam.width_px * cam.pixel_pitch_um * 1e-3
    half_h_mm = 0.5 * cam.height_px * cam.pixel_pitch_um * 1e-3
    x0, y0 = cam.principal_point_mm
    if abs(x0) > half_w_mm or abs(y0) > half_h_mm:
        raise SceneError(f"({x0:g}, {y0:g}) mm is outside the {2 * half_w_mm:g} x {2 * half_h_mm:g} mm format; expected "
                         "the principal point's offset from the format's centre, within it",
                         file=file, table="camera", key="principal_point_mm")
    # the format must subtend less than 180 degrees: a pinhole cannot image beyond it
    half_diag_mm = 0.5 * math.hypot(cam.width_px, cam.height_px) * cam.pixel_pitch_um * 1e-3
    if half_diag_mm / cam.focal_length_mm > 20:
        raise SceneError(f"the format's half-diagonal ({half_diag_mm:.1f} mm) is over 20 focal lengths; "
                         "check focal_length_mm and pixel_pitch_um (units: mm and um)",
                         file=file, table="camera", key="focal_length_mm")
    if not terrain:
        # last: the one check that depends on the machine comes after every check of the scene itself
        check_frame_memory(scene)


def _check_scene_kind(raw: dict, *, source: str, origins: dict | None = None) -> None:
    """Refuse tables and keys that belong to the other scene kind (``spec(scenes=...)``).

    ``origins`` maps ``(table, key)`` to where a value came from when not from the file
    (``--set``), so that the message blames the right source.
    """
    info = raw.get("scene", {})
    kind = info.get("kind", "stellar") if isinstance(info, dict) else "stellar"
    if kind not in SCENE_KINDS:
        return  # the per-key check of scene.kind names the problem
    origins = origins or {}
    for table, body in raw.items():
        cls = TABLES.get(table)
        if cls is None:
            continue
        owners = TABLE_SCENES.get(table, SCENE_KINDS)
        if kind not in owners:
            src = next((o for (t, _), o in origins.items() if t == table), source)
            raise SceneError(f"a {kind} scene has no [{table}] table (it belongs to {' and '.join(owners)} scenes)",
                             file=src, table=table)
        if not isinstance(body, dict):
            continue
        for f in dataclasses.fields(cls):
            owners = f.metadata.get("scenes", SCENE_KINDS) if f.metadata else SCENE_KINDS
            if f.name in body and kind not in owners:
                raise SceneError(f"a {kind} scene has no key {table}.{f.name} (it belongs to "
                                 f"{' and '.join(owners)} scenes)", file=origins.get((table, f.name), source),
                                 table=table, key=f.name)


def parse_scene(raw: dict, *, source: str = "<memory>", origins: dict | None = None) -> Scene:
    """Validate a scene given as a nested dict (parsed TOML).

    ``origins`` maps ``(table, key)`` to the source of values that did not come from ``source``
    (``--set``, ``--seed``), for the messages.
    """
    for table in raw:
        if table not in TABLES:
            raise SceneError(f"unknown table{_did_you_mean(table, TABLES)}; allowed tables: "
                             + ", ".join(TABLES), file=source, table=table)
    for table in REQUIRED_TABLES:
        if table not in raw:
            raise SceneError("missing table", file=source, table=table)
    _check_scene_kind(raw, source=source, origins=origins)
    kwargs = {t: _build(cls, raw[t], file=source, table=t, origins=origins) for t, cls in TABLES.items() if t in raw}
    scene = Scene(**kwargs, source=source)
    try:
        validate_scene(scene)
    except SceneError as exc:
        raise _blame(exc, source, origins or {}) from None
    return scene


def _blame(exc: SceneError, source: str, origins: dict) -> SceneError:
    """A check across keys names the scene file; where the key it names was given by ``--set``, ``--seed`` or
    ``--sweep``, that source instead, and where other values were (its table's first), the file with them."""
    exact = origins.get((exc.table, exc.key))
    if exact is not None:
        return SceneError(exc.detail, file=exact, table=exc.table, key=exc.key)
    # a check across tables may hinge on a value given elsewhere: name every command-line source
    others = sorted({o for (t, _), o in origins.items() if t == exc.table}) or sorted(set(origins.values()))
    if others:
        return SceneError(exc.detail, file=f"{source} with {' and '.join(others)}", table=exc.table, key=exc.key)
    return exc


_BARE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


#: the deepest nesting of arrays or tables a scene or an override may have (a scene needs 2)
MAX_NESTING = 16


def _nesting(text: str) -> int:
    """The deepest bracket nesting of ``text`` (quotes not parsed: an upper bound)."""
    depth = deepest = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def parse_override(text: str, *, source: str = "--set") -> tuple[list[str], Any]:
    """Split ``table.key=value`` into (["table", "key"], value); value parsed as TOML.

    A bare word (``gaussian``) is taken as a string for convenience; anything else must be a
    TOML value (``1.5``, ``true``, ``"x"``, ``[0.0, 0.0]``). ``source`` names the option in messages
    (``--set``, ``--sweep``).
    """
    if "=" not in text:
        raise SceneError(f"override {text!r} is not of the form table.key=value", file=source)
    path, value_text = text.split("=", 1)
    parts = [p.strip() for p in path.strip().split(".")]
    if len(parts) < 2 or any(not p for p in parts):
        raise SceneError(f"override {text!r}: the key must be table.key (e.g. camera.focal_length_mm=150)",
                         file=source)
    value_text = value_text.strip()
    if _nesting(value_text) > MAX_NESTING:
        raise SceneError(f"{value_text[:20]}...: nested deeper than {MAX_NESTING} arrays or tables", file=source,
                         table=".".join(parts[:-1]), key=parts[-1])
    try:
        value = tomllib.loads(f"v = {value_text}")["v"]
    except RecursionError:
        raise SceneError(f"nested deeper than {MAX_NESTING} arrays or tables", file=source,
                         table=".".join(parts[:-1]), key=parts[-1]) from None
    except tomllib.TOMLDecodeError:
        if value_text not in ("true", "false") and _BARE.match(value_text):
            value = value_text
        else:
            raise SceneError(f"cannot read {value_text!r} as a TOML value (numbers as 1.5, booleans as "
                             'true/false, strings in quotes "x", lists as [1.0, 2.0])',
                             file=source, table=".".join(parts[:-1]), key=parts[-1]) from None
    return parts, value


def apply_overrides(raw: dict, overrides: list[str], *, source: str = "--set") -> dict:
    """Return a copy of ``raw`` with ``--set`` overrides applied (keys checked against the schema);
    ``source`` names the option in messages."""
    import copy

    out = copy.deepcopy(raw)
    for text in overrides:
        parts, value = parse_override(text, source=source)
        table = parts[0]
        if table not in TABLES:
            raise SceneError(f"unknown table{_did_you_mean(table, TABLES)}", file=source, table=table)
        cls = TABLES[table]
        if len(parts) == 3 and (table, parts[1]) in SUBTABLES:
            sub = SUBTABLES[(table, parts[1])]
            valid = [f.name for f in dataclasses.fields(sub)]
            tname = f"{table}.{parts[1]}"
            if parts[2] not in valid:
                raise SceneError(f"unknown key{_did_you_mean(parts[2], valid)}", file=source, table=tname,
                                 key=parts[2])
            out.setdefault(table, {}).setdefault(parts[1], {})[parts[2]] = value
            continue
        valid = [f.name for f in dataclasses.fields(cls)]
        if len(parts) != 2 or parts[1] not in valid:
            key = ".".join(parts[1:])
            raise SceneError(f"unknown key{_did_you_mean(key, valid)}", file=source, table=table, key=key)
        out.setdefault(table, {})[parts[1]] = value
    return out


def load_scene(path: str | Path, overrides: list[str] | None = None, seed: int | None = None) -> Scene:
    """Read, override and validate a scene file.

    Parameters
    ----------
    path : path-like
        The TOML scene file.
    overrides : list of str
        ``table.key=value`` strings (``--set``).
    seed : int, optional
        Replaces ``scene.seed`` (``--seed``).
    """
    p = Path(path)
    if not p.is_file():
        raise SceneError("scene file not found" if not p.exists() else "not a file", file=str(p))
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8-sig"))  # a byte-order mark is not TOML
    except RecursionError:
        raise SceneError(f"not valid TOML: nested deeper than {MAX_NESTING} arrays or tables", file=str(p)) from None
    except UnicodeDecodeError:
        raise SceneError("not a UTF-8 text file (expected a TOML scene)", file=str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"not valid TOML: {exc}", file=str(p)) from None
    raw = apply_overrides(raw, list(overrides or []))
    origins = {}
    for o in overrides or []:
        parts = parse_override(o)[0]
        origins[(".".join(parts[:-1]), parts[-1])] = "--set"
    if seed is not None:
        if seed < 0:
            raise SceneError("--seed must be >= 0", file="--seed")
        raw.setdefault("scene", {})["seed"] = seed
        origins[("scene", "seed")] = "--seed"
    return parse_scene(raw, source=str(p), origins=origins)


def scene_to_dict(scene: Scene) -> dict:
    """The resolved scene as a TOML-ready dict (defaults filled in, absent optionals dropped)."""
    out: dict[str, Any] = {}
    kind = scene.scene.kind
    for table in TABLES:
        if kind not in TABLE_SCENES.get(table, SCENE_KINDS):
            continue  # the other kind's tables: not part of this scene
        obj = getattr(scene, table)
        d = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v is None or kind not in f.metadata.get("scenes", SCENE_KINDS):
                continue
            if dataclasses.is_dataclass(v):
                v = {g.name: getattr(v, g.name) for g in dataclasses.fields(v)}
            elif isinstance(v, tuple):
                v = list(v)
            d[f.name] = v
        out[table] = d
    return out


def scene_to_toml(scene: Scene) -> str:
    """The resolved scene as TOML text (what ``scene.toml`` in an output folder holds)."""
    return tomli_w.dumps(scene_to_dict(scene))


def scene_hash(scene: Scene) -> str:
    """SHA-256 of the resolved scene's TOML text (provenance)."""
    return hashlib.sha256(scene_to_toml(scene).encode()).hexdigest()

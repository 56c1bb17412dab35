"""The one registry of stellarframe's Mitsuba plugins (the star sensor, the frame sensor, ``stellarlight``).

Mitsuba builds a plugin from a dict of plain properties, so a Python plugin cannot be handed its
configuration (a dataclass, NumPy tables) through ``mi.load_dict``. A :class:`PluginRegistry` binds
each configuration to a plugin type name of its own, registered with Mitsuba for the current
variant; the scene dict names that type. Used as a context manager, it frees every configuration
it holds on exit, and a stale name then fails loudly instead of rendering with another scene's
configuration. Nothing is kept at module level: two registries (threads, tests) never share state.
"""

from __future__ import annotations

import itertools
import uuid
from typing import Any, Callable

__all__ = ["PluginRegistry"]


class PluginRegistry:
    """Configurations of Mitsuba plugins for the scenes built inside one ``with`` block."""

    def __init__(self) -> None:
        self._configs: dict[str, Any] = {}
        self._tag = uuid.uuid4().hex[:12]
        self._count = itertools.count()

    def __enter__(self) -> "PluginRegistry":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Free every configuration (their Dr.Jit tables go with the plugin instances)."""
        self._configs.clear()

    def add(self, kind: str, make_class: Callable[[], type], config: Any) -> str:
        """Register a plugin built by ``make_class()`` for the current variant, bound to ``config``.

        Parameters
        ----------
        kind : {"sensor", "integrator"}
            Mitsuba's plugin kind.
        make_class : callable
            Returns the plugin class (defined for the variant that is set); its constructor takes
            ``(props, config)``.
        config : object
            Handed to the constructor.

        Returns
        -------
        str
            The plugin type name for the scene dict's ``"type"``.
        """
        import mitsuba as mi

        register = {"sensor": mi.register_sensor, "integrator": mi.register_integrator}[kind]
        name = f"stellarframe_{kind}_{self._tag}_{next(self._count)}"
        self._configs[name] = config
        cls = make_class()
        configs = self._configs

        def build(props, name=name):
            if name not in configs:
                raise RuntimeError(f"Mitsuba plugin {name} was used after its registry was closed")
            return cls(props, configs[name])

        register(name, build)
        return name

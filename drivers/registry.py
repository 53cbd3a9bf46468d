"""Name -> class registries, resolved lazily: device backends here, estimators and laws in ``servo_app``.

A :class:`Registry` maps a config name (``"sr300"``, ``"rgbd"``, ``"pbvs"``) to
``"module:Class"``. Resolving a name imports only that module, and a backend
module never imports its vendor library (that happens in ``open()``), so
listing and resolving names is cheap and works on every machine.

Adding an entry is one line in the registry's literal (or :meth:`Registry.add`
for a plug-in); nothing else keeps a list of names.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Iterator, Mapping, MutableMapping
from typing import Any, Generic, Literal, TypeVar, cast

from drivers.device import Device

Kind = Literal["camera", "robot", "agv"]

T = TypeVar("T")


class UnknownBackend(KeyError):
    """A config named an entry (backend, estimator, law) that no registry holds."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


def suggestion(name: object, choices: list[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(str(name), choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class Registry(MutableMapping[str, str], Generic[T]):
    """Config names of one kind (``kind``: "camera", "estimator", "law"...) -> ``"module:Class"``.

    A mutable mapping of name -> target, so tests can ``monkeypatch.setitem`` an
    entry; :meth:`resolve` imports the module and returns the registered object
    (``T``: the class, e.g. ``type[Device]``).
    """

    def __init__(self, kind: str, entries: Mapping[str, str]) -> None:
        self.kind = kind
        self._entries: dict[str, str] = dict(entries)

    # -- mapping protocol ------------------------------------------------------------------
    def __getitem__(self, name: str) -> str:
        return self._entries[name]

    def __setitem__(self, name: str, target: str) -> None:
        if ":" not in target:
            raise ValueError(f"{self.kind} {name!r}: target must be 'module:Class', got {target!r}")
        self._entries[name] = target

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    # -- lookups ---------------------------------------------------------------------------
    def names(self) -> list[str]:
        """Known names, sorted."""
        return sorted(self._entries)

    def add(self, name: str, target: str) -> None:
        """Register ``name`` -> ``"module:Class"`` (a plug-in entry)."""
        self[name] = target

    def unknown(self, name: object) -> UnknownBackend:
        """The error for a name this registry does not hold (lists the known ones)."""
        known = self.names()
        return UnknownBackend(
            f"unknown {self.kind} {name!r}{suggestion(name, known)}; known {self.kind}s: {', '.join(known)}"
        )

    def resolve(self, name: str) -> T:
        """The class registered as ``name``.

        Raises:
            UnknownBackend: no such name (the message lists the known ones).
            ImportError: the entry's module failed to import.
        """
        try:
            target = self._entries[name]
        except (KeyError, TypeError):
            raise self.unknown(name) from None
        module_name, _, attr = target.partition(":")
        module = importlib.import_module(module_name)
        return cast("T", getattr(module, attr))

    def classes(self) -> dict[str, T]:
        """Every entry resolved (imports every module): name -> class, in name order."""
        return {name: self.resolve(name) for name in self.names()}


#: Camera backends (``camera.backend`` in a config).
CAMERAS: Registry[type[Device]] = Registry(
    "camera backend",
    {
        "mock": "drivers.mock.camera:MockCamera",
        "mujoco": "drivers.mujoco.camera:MujocoCamera",
        "sr300": "drivers.realsense:SR300Camera",
        "basler": "drivers.basler:BaslerCamera",
        "replay": "drivers.replay:ReplayCamera",
    },
)
#: Arm backends (``robot.backend``).
ROBOTS: Registry[type[Device]] = Registry(
    "robot backend",
    {
        "mock": "drivers.mock.robot:MockRobot",
        "mujoco": "drivers.mujoco.robot:MujocoRobot",
        "panda": "drivers.franka:PandaRobot",
        "fr3": "drivers.franka:FR3Robot",
        "ssc32": "drivers.ssc32:SSC32Robot",
    },
)
#: Target-carrier backends (``agv.backend``).
AGVS: Registry[type[Device]] = Registry(
    "agv backend",
    {
        "mock": "drivers.mock.agv:MockAGV",
        "mujoco": "drivers.mujoco.agv:MujocoAGV",
        "agv-serial": "drivers.agv_serial:SerialAGV",
    },
)

#: kind -> registry of that kind's backends.
BACKENDS: dict[str, Registry[type[Device]]] = {"camera": CAMERAS, "robot": ROBOTS, "agv": AGVS}


def _registry(kind: str) -> Registry[type[Device]]:
    if kind not in BACKENDS:
        raise UnknownBackend(f"unknown device kind {kind!r}; known: {', '.join(sorted(BACKENDS))}")
    return BACKENDS[kind]


def names(kind: Kind) -> list[str]:
    """Known backend names of one kind, sorted."""
    return _registry(kind).names()


def resolve(kind: Kind, name: str) -> type[Device]:
    """The backend class for ``name`` (e.g. ``resolve("camera", "sr300")``)."""
    return _registry(kind).resolve(name)


def describe(kind: Kind, name: str) -> Any:
    """``"module:Class"`` of a backend (for messages)."""
    return _registry(kind)[name]

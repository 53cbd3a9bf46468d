"""Common base of every device: lifecycle, context manager, typed parameters.

Every backend class:

* declares ``Params``, a pydantic model of its config keys (``extra="forbid"``,
  strict numbers and booleans, SI units), validated before any device opens;
* is built with ``Backend(params, context)`` where ``context`` holds resources
  shared between backends of one run (e.g. the MuJoCo world);
* imports its vendor library only inside ``open()`` (see ``drivers._lazy``),
  so ``import drivers`` works on machines without any vendor runtime.
"""

from __future__ import annotations

import abc
import threading
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, GetCoreSchemaHandler
from pydantic_core import CoreSchema

from drivers.errors import DeviceNotOpen
from drivers.types import DeviceInfo

T = TypeVar("T")
_D = TypeVar("_D", bound="Device")


#: Core-schema types whose validation :class:`BackendParams` makes strict.
_STRICT_SCALARS = frozenset({"int", "float", "bool"})
#: Core-schema keys that hold values or serialisers, not validation schemas.
_NOT_SCHEMAS = frozenset({"default", "metadata", "serialization", "ref"})


def _strict_scalars(schema: Any) -> Any:
    """A copy of a pydantic core schema with every int, float and bool schema strict.

    Containers keep their lax conversions (a YAML list fills a tuple, a string a
    ``Path``); only the scalars inside them lose theirs. Strict follows pydantic:
    an int is a valid float, nothing else converts.
    """
    if isinstance(schema, list):
        return [_strict_scalars(item) for item in schema]
    if not isinstance(schema, dict):
        return schema
    out = {k: (v if k in _NOT_SCHEMAS else _strict_scalars(v)) for k, v in schema.items()}
    if out.get("type") in _STRICT_SCALARS:
        out["strict"] = True
    return out


class BackendParams(BaseModel):
    """Base for per-backend config models: unknown keys are errors, numbers and booleans are strict.

    Strict like the stage parameters of the run configuration (``servo_app.params``):
    YAML ``"30"`` is not an int, ``30.0`` is not an int, ``1`` or ``"yes"`` is not
    a bool; an int is accepted where a float is expected. The error names the key
    (``fps: Input should be a valid integer``). Containers still convert (a YAML
    list is a valid tuple, a string a valid path), so the whole-model
    ``strict=True`` of pydantic, which refuses those too, is not used; instead
    every int/float/bool in the model's validation schema is made strict, nested
    models, tuples and optional values included.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

    @classmethod
    def __get_pydantic_core_schema__(
        cls, source: type[BaseModel], handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        schema: CoreSchema = _strict_scalars(handler(source))
        return schema


class BackendContext:
    """Resources shared by the backends of one run (thread-safe, lazily built).

    ``context.shared("mujoco.world", factory)`` returns the same object to the
    camera, robot and AGV backends so they act on one simulated world.
    """

    def __init__(self, **values: Any) -> None:
        self._values: dict[str, Any] = dict(values)
        self._lock = threading.RLock()  # a factory may read the context

    def shared(self, key: str, factory: Callable[[], T]) -> T:
        with self._lock:
            if key not in self._values:
                self._values[key] = factory()
            return self._values[key]

    def get(self, key: str, default: Any = None) -> Any:
        with self._lock:
            return self._values.get(key, default)

    def set(self, key: str, value: Any) -> None:
        with self._lock:
            self._values[key] = value


class Device(abc.ABC):
    """Open/close lifecycle shared by cameras, robots and AGVs."""

    #: Registry name of the backend (e.g. ``"mock"``, ``"sr300"``).
    backend_name: ClassVar[str] = ""
    Params: ClassVar[type[BackendParams]] = BackendParams

    def __init__(self, params: BackendParams | None = None, context: BackendContext | None = None):
        self.params = params if params is not None else self.Params()
        self.context = context if context is not None else BackendContext()
        self._is_open = False

    # -- lifecycle ---------------------------------------------------------
    def open(self) -> None:
        """Connect to the device. Idempotent."""
        if not self._is_open:
            self._open()
            self._is_open = True

    def close(self) -> None:
        """Release the device. Idempotent; never raises for an already closed device."""
        if self._is_open:
            try:
                self._close()
            finally:
                self._is_open = False

    @property
    def is_open(self) -> bool:
        return self._is_open

    def __enter__(self: _D) -> _D:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_open(self) -> None:
        if not self._is_open:
            raise DeviceNotOpen(f"{type(self).__name__} is not open; call open() or use 'with'")

    # -- to implement ------------------------------------------------------
    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def info(self) -> DeviceInfo:
        """Model, serial and firmware of the device (valid once open; ``DeviceNotOpen`` before)."""

    @classmethod
    def find(cls) -> list[DeviceInfo]:
        """List attached devices this backend can open (empty if none)."""
        return []


class FixedIdentity(Device):
    """Base of backends whose identity is set by their class, not read from a device (mocks, simulations).

    ``info()`` (once open) reports ``device_model``, ``firmware`` and
    :meth:`_serial`; ``find()`` lists the one device such a backend can always
    open, with ``default_serial``.
    """

    #: Model name reported by ``info()`` and ``find()``.
    device_model: ClassVar[str]
    #: Serial number ``find()`` lists (and ``info()`` reports unless :meth:`_serial` says otherwise).
    default_serial: ClassVar[str]
    firmware: ClassVar[str] = ""

    def info(self) -> DeviceInfo:
        self._require_open()
        return self._identity(self._serial())

    @classmethod
    def find(cls) -> list[DeviceInfo]:
        return [cls._identity(cls.default_serial)]

    @classmethod
    def _identity(cls, serial: str) -> DeviceInfo:
        return DeviceInfo(
            backend=cls.backend_name, model=cls.device_model, serial=serial, firmware=cls.firmware
        )

    def _serial(self) -> str:
        """Serial number of this instance (default ``default_serial``; mocks take it from their params)."""
        return self.default_serial

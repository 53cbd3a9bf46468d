"""Pick one attached device by serial number, with errors that list what is attached.

Shared by the vendor camera backends (``sr300``, ``basler``): each one lists its
devices as ``DeviceInfo`` values (``find()``) and calls :func:`select_device`
so a wrong serial always yields the same, actionable ``DeviceNotFound`` message.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from drivers.errors import DeviceNotFound
from drivers.types import DeviceInfo


def describe(devices: Sequence[DeviceInfo]) -> str:
    """Human list of attached devices: ``"'Model' serial S, ..."`` or ``"none attached"``."""
    if not devices:
        return "none attached"
    return ", ".join(f"'{d.model}' serial {d.serial}" for d in devices)


def select_device(
    devices: Sequence[DeviceInfo],
    *,
    backend: str,
    serial: str | None = None,
    accept: Callable[[DeviceInfo], bool] | None = None,
    what: str = "device",
) -> DeviceInfo:
    """The device with ``serial``, or the first one ``accept`` allows when ``serial`` is None.

    Args:
        devices: what the backend enumerated (in enumeration order).
        backend: registry name, for the message (e.g. ``"sr300"``).
        serial: exact serial number wanted, or None for "the first acceptable".
        accept: filter used only when ``serial`` is None (e.g. "is an SR300").
        what: noun for the message (e.g. ``"SR300 camera"``).

    Raises:
        DeviceNotFound: nothing matches; the message lists the attached serials.
    """
    if serial is not None:
        for dev in devices:
            if dev.serial == serial:
                return dev
        raise DeviceNotFound(f"{backend}: no {what} with serial '{serial}'; attached: {describe(devices)}")
    for dev in devices:
        if accept is None or accept(dev):
            return dev
    raise DeviceNotFound(
        f"{backend}: no {what} found; attached: {describe(devices)}. "
        "Check the cable/network and that no other process holds the camera."
    )

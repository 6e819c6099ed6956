"""Where torch trains a model: ``"auto"`` (a CUDA GPU where torch sees one, else the CPU, the
default of every trainer), ``"cpu"`` or ``"cuda"`` (refused, with a one-line error, where torch
sees no GPU). :func:`device_name` is what a trainer records of the device it used: ``"cpu"`` or
the GPU's name (``torch.cuda.get_device_name``)."""

from __future__ import annotations

from host.errors import SoftLoopError

__all__ = ["DEVICES", "DeviceError", "resolve_device", "device_name", "synchronize"]

#: the device names every trainer and ``--device`` option accepts
DEVICES = ("auto", "cpu", "cuda")


class DeviceError(SoftLoopError):
    """The asked-for torch device is unknown or not available here."""


def resolve_device(name: str, error: type[DeviceError] = DeviceError):
    """A ``torch.device`` for ``name`` (one of :data:`DEVICES`); ``error`` is the class raised."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise error("device 'cuda' was asked for but torch sees no CUDA GPU here "
                        f"(torch {torch.__version__}); use device 'cpu' or 'auto'")
        return torch.device("cuda")
    if name == "cpu":
        return torch.device("cpu")
    raise error(f"unknown device {name!r}: use one of {', '.join(DEVICES)}")


def device_name(dev) -> str:
    """``"cpu"``, or the name of the GPU ``dev`` is on (e.g. ``"NVIDIA H100 80GB HBM3"``)."""
    import torch

    dev = torch.device(dev)
    if dev.type == "cuda":
        return str(torch.cuda.get_device_name(dev))
    return dev.type


def synchronize(dev) -> None:
    """Wait for the work queued on ``dev`` (a GPU runs asynchronously), before reading a clock."""
    import torch

    if torch.device(dev).type == "cuda":
        torch.cuda.synchronize(dev)

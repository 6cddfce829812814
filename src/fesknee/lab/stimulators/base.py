"""What every stimulator shares: the error a driver raises when the device fails or stops answering."""

from __future__ import annotations

__all__ = ["StimulatorError"]


class StimulatorError(RuntimeError):
    """The stimulator failed or stopped answering (a disconnect)."""

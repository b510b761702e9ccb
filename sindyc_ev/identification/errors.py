"""The identification error (defined with every other one in :mod:`sindyc_ev.errors`)."""

from __future__ import annotations

from sindyc_ev.errors import IdentificationError

__all__ = ["IdentificationError"]

"""The survivors' optimum under its short path: :func:`survivors_optimum` is
:func:`coalform.optimum.survivors.survivors_optimum`, the same object (documented there)."""

from __future__ import annotations

from coalform.optimum.survivors import survivors_optimum

__all__ = ["survivors_optimum"]

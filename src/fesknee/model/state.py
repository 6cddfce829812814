"""The full model's state, by name: six numbers per plant, indexed by the constants here (no bare ``x[4]``)."""

from __future__ import annotations

__all__ = ["STATE_NAMES", "K_Q", "K_H", "F_Q", "F_H", "THETA", "OMEGA"]

STATE_NAMES = ("K_q", "K_h", "F_q", "F_h", "theta", "omega")
"""Names of the full model's six states, in order (Eq. 9-10)."""

K_Q, K_H, F_Q, F_H, THETA, OMEGA = range(len(STATE_NAMES))
"""Indices of the full model's state (:data:`STATE_NAMES`): ``x[THETA]`` is the knee angle [rad], ``x[OMEGA]``
its rate [rad/s], ``x[F_Q]`` and ``x[F_H]`` the muscles' forces [N], ``x[K_Q]`` and ``x[K_H]`` their stiffness."""

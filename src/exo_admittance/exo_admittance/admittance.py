"""First-order joint-space admittance model (paper eqs. 15-16).

τ_j θ̇_j^ref + θ_j^ref = a_j Γ̂_j (eq. 15): seen from the operator, each joint
is a spring of stiffness 1/a_j [N·m/rad] and a damper of τ_j/a_j
[N·m·s/rad] about the zero posture (arm hanging). The paper leaves open
where the spring is anchored; with a rest posture θ_0 the model is
τ_j θ̇_j^ref + θ_j^ref − θ_0,j = a_j Γ̂_j, the same spring about θ_0 (θ_0 = 0:
eq. 15 as printed). Discretised exactly under a zero-order hold of Γ̂
(eq. 16). Pure module: numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from exo_core.numeric import clip


class AdmittanceError(ValueError):
    """Invalid admittance or PD parameters."""


def _positive_vector(name: str, values: Sequence[float] | np.ndarray, size: int | None,
                     allow_zero: bool = False) -> np.ndarray:
    v = np.array(values, dtype=float).reshape(-1)
    if size is not None and v.shape != (size,):
        raise AdmittanceError(f"{name} must have {size} values, not {v.size}")
    bad = ~np.isfinite(v) | ((v < 0) if allow_zero else (v <= 0))
    if np.any(bad):
        raise AdmittanceError(f"{name} must be finite and {'>= 0' if allow_zero else '> 0'}: "
                              f"{v.tolist()}")
    return v


class FirstOrderAdmittance:
    """Reference generator θ^ref [rad] from the fused torque Γ̂ [N·m].

    :param time_constant: τ_j [s] per joint.
    :param gain: a_j [rad/(N·m)] per joint.
    :param sample_period: Δt [s].
    :param position: initial θ^ref [rad] (default zero).
    :param rest: θ_0 [rad], where the spring is anchored (default zero: the arm hanging).
    :raises AdmittanceError: for values that are not finite and positive, or
        lengths that differ.
    """

    def __init__(self, time_constant: Sequence[float], gain: Sequence[float],
                 sample_period: float, position: Sequence[float] | None = None,
                 rest: Sequence[float] | None = None) -> None:
        tau = _positive_vector("time_constant", time_constant, None)
        self._n = tau.size
        self._position = np.zeros(self._n)
        self._velocity = np.zeros(self._n)
        self._target = np.empty(self._n)
        self.rest = np.zeros(self._n)
        self.set_parameters(tau, gain, sample_period)
        if rest is not None:
            self.set_rest(rest)
        if position is not None:
            self.reset(position)

    @property
    def size(self) -> int:
        return self._n

    @property
    def position(self) -> np.ndarray:
        """θ^ref [rad] (the model's buffer: copy to keep)."""
        return self._position

    @property
    def velocity(self) -> np.ndarray:
        """θ̇^ref [rad/s] at the end of the last step, from eq. 15 with Γ̂ held."""
        return self._velocity

    def set_parameters(self, time_constant: Sequence[float], gain: Sequence[float],
                       sample_period: float) -> None:
        """New τ, a or Δt from the next step on; θ^ref carries over (no jump)."""
        tau = _positive_vector("time_constant", time_constant, self._n)
        a = _positive_vector("gain", gain, self._n)
        if not (np.isfinite(sample_period) and sample_period > 0):
            raise AdmittanceError(f"sample_period must be > 0, not {sample_period}")
        self.time_constant, self.gain, self.sample_period = tau, a, float(sample_period)
        self._decay = np.exp(-sample_period / tau)  # e^{-Δt/τ_j}, eq. 16

    def set_rest(self, rest: Sequence[float] | np.ndarray) -> None:
        """A new rest posture θ_0 [rad] from the next step on (θ^ref carries over).

        :raises AdmittanceError: for values that are not finite or a wrong length.
        """
        r = np.asarray(rest, dtype=float).reshape(-1)
        if r.shape != (self._n,) or not np.all(np.isfinite(r)):
            raise AdmittanceError(f"rest posture must be {self._n} finite values")
        self.rest = r.copy()

    def reset(self, position: Sequence[float] | np.ndarray) -> None:
        """Set θ^ref (e.g. to the measured posture when the loop starts)."""
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (self._n,) or not np.all(np.isfinite(p)):
            raise AdmittanceError(f"position must be {self._n} finite values")
        self._position[:] = p
        self._velocity[:] = 0.0

    def step(self, torque: np.ndarray) -> np.ndarray:
        """θ^ref[k+1] = e^{-Δt/τ} θ^ref[k] + (1 - e^{-Δt/τ}) (a Γ̂[k] + θ_0) (eq. 16;
        θ_0 = 0 as printed).

        :param torque: Γ̂[k] [N·m], finite (checked at the node boundary).
        :returns: θ^ref[k+1] [rad] (the model's buffer).
        """
        position, target = self._position, self._target
        np.multiply(self.gain, torque, out=target)
        target += self.rest  # the equilibrium a Γ̂ + θ_0 under the held Γ̂
        position -= target  # exact: the distance to it decays by e^{-Δt/τ}
        position *= self._decay
        position += target
        # θ̇ = (a Γ̂ + θ_0 - θ) / τ, eq. 15.
        np.subtract(target, position, out=self._velocity)
        self._velocity /= self.time_constant
        return position


def limit_reference(position: np.ndarray, previous: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, max_step: np.ndarray) -> bool:
    """Clamp a new reference in place: at most ``max_step`` [rad] from ``previous``
    (a velocity limit times Δt) and within [lower, upper] [rad].

    :returns: True when anything was clamped.
    """
    before = position.tolist()  # lists: numpy's != and any cost ~1 µs more
    clip(position, previous - max_step, previous + max_step, out=position)
    clip(position, lower, upper, out=position)
    return position.tolist() != before


def stop_at_limits(velocity: np.ndarray, position: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray) -> np.ndarray:
    """Zero, in place, a reference velocity [rad/s] that points past a joint limit the
    (clamped) reference position [rad] sits on, so the PD damping does not push there.

    :returns: ``velocity``.
    """
    at_lower, at_upper = position <= lower, position >= upper
    if any((at_lower | at_upper).tolist()):  # rare: the masks only then (a list: ~1 µs less)
        velocity[(at_lower & (velocity < 0)) | (at_upper & (velocity > 0))] = 0.0
    return velocity

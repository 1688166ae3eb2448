"""The estimator's Python paths outside the usual cycle: start-up, re-acquiring the speed
when every wheel disagrees with the prediction, and the ground-speed gate.

They run rarely (or are a few float operations), so they stay in plain numpy; the usual
cycle's per-wheel work is in :mod:`.cycle`.
"""

from __future__ import annotations

import numpy as np

from ..core.vehicle import BoolArray, FloatArray
from . import cycle as cy
from .gating import WheelGate
from .settings import EstimatorSettings
from .speed import SpeedFilter
from .wheels import Mat, WheelRateBank

#: consecutive cycles with every wheel outside the gate before the speed is re-acquired
REACQUIRE_CYCLES = 5


class Recovery:
    """Start-up and re-acquisition of the central speed filter (see module docstring)."""

    def __init__(self, settings: EstimatorSettings, speed: SpeedFilter,
                 storage: Mat | None = None) -> None:
        self._s = settings
        self._speed = speed
        #: [cycles with every wheel outside the gate, ground speeds rejected in a row]
        #: (an array: the fused cycle of .fused resets them on an ordinary cycle)
        self.st = np.zeros(2) if storage is None else storage
        self.st[:] = 0.0

    def initialise(self, t: float, omega: FloatArray, fresh: BoolArray, ground: float | None,
                   bank: WheelRateBank, gate: WheelGate, radius_m: FloatArray) -> None:
        """First frame: the wheels start at their samples, the speed at the ground speed,
        else the median wheel, else standstill with a wide variance."""
        bank.reset_wheels(fresh, omega)
        gate.first_contact(t, fresh)
        if ground is not None:
            self._speed.initialise(ground, self._s.ground_speed_noise_mps ** 2)
        elif np.count_nonzero(fresh):
            v0 = float(np.median(omega[fresh] * radius_m[fresh]))
            self._speed.initialise(v0, (0.05 * abs(v0) + 0.2) ** 2)
        else:
            self._speed.initialise(0.0, 100.0)

    def wheel_row(self, sc: Mat, wk: Mat, warnings: list[str]) -> tuple[float, float] | None:
        """The fused wheel row ``(z, var)`` of this cycle (``z = V − V̂ ε``, see
        :mod:`.speed`), or None.  After :data:`REACQUIRE_CYCLES` cycles with every wheel
        outside the gate, the wheels that agree with their median are taken and the speed's
        variance is widened: then it is the prediction that is lost, not the wheels."""
        status = sc[cy.S_FUSE]
        if status == cy.FUSE_NONE:
            return None
        st = self.st
        if status == cy.FUSE_OK:
            st[0] = 0.0
            return float(sc[cy.S_Z]), float(sc[cy.S_ZVAR])
        st[0] += 1.0
        if st[0] < REACQUIRE_CYCLES:
            return None
        cand = wk[cy.W_GOOD] != 0.0
        v_eq = wk[cy.W_VEQ]
        v_var = wk[cy.W_VEQV]
        med = float(np.median(v_eq[cand]))
        ok = cand & (np.abs(v_eq - med) <= self._s.wheel_gate_sigma * np.sqrt(v_var)
                     + 0.02 * abs(med) + 0.1)
        if not np.count_nonzero(ok):
            return None
        off = med - self._speed.speed_mps
        warnings.append(f"speed re-acquired from the wheels (prediction off by {off:+.2f}"
                        " m/s)")
        self._speed.inflate_speed(off * off)
        st[0] = 0.0
        w = 1.0 / v_var[ok]
        wsum = float(w.sum())
        return float((w * v_eq[ok]).sum()) / wsum, 1.0 / wsum

    def gate_ground(self, ground: float, warnings: list[str]) -> bool:
        """Whether to use the ground speed; after ``ground_reject_limit`` rejections in a
        row it is trusted and the speed re-acquired."""
        s = self._s
        nu = ground - self._speed.speed_mps
        var = self._speed.speed_var + s.ground_speed_noise_mps ** 2
        st = self.st
        if nu * nu <= s.ground_gate_sigma ** 2 * var:
            st[1] = 0.0
            return True
        st[1] += 1.0
        if st[1] >= s.ground_reject_limit:
            warnings.append(f"ground speed disagrees by {nu:+.2f} m/s for "
                            f"{int(st[1])} samples: trusted, speed re-acquired")
            self._speed.inflate_speed(nu * nu)
            st[1] = 0.0
            return True
        warnings.append(f"ground speed {ground:.2f} m/s rejected (innovation {nu:+.2f} m/s)")
        return False

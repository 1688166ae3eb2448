"""The recorder's per-cycle outputs framed by compiled code (:mod:`.mcap_kernels`) straight
into an MCAP bag's staging buffer (:class:`.bag_journal.McapQueue`).

:class:`StagedOutputs` is what :class:`.bag_outputs.OutputRecorder` uses once its templates
are checked, when the bag is an MCAP bag framed here.  Anything it declines (an input of
another type or size, a bad torque, a stamp out of range) it leaves untouched and says so,
and the recorder writes that cycle through its Python path, which raises as it always did.
For its first cycles of each kind it compares its records with the Python path's bytes
framed as rosbags frames a message; a difference undoes that put and turns it off for good
(``active``).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from ..pipeline import CycleOutput
from .bag_journal import MCAP_MESSAGE, McapQueue, StagedPlan
from .bag_status import StatusParts
from .bag_writer import BagWriter
from .mcap_kernels import (
    BAD_BASE,
    BAD_SPACE,
    N_PARTS,
    N_PLAN,
    P_CIDS,
    P_N,
    P_OFFSETS,
    P_TRIP,
    S_TRIP,
    SPLIT,
    ST_POS,
    commands_size,
    stage_commands,
    stage_status,
    status_size,
)

#: the first cycles of each kind (commands only, with the status topics) compared with the
#: Python path's bytes
CHECKED_CYCLES = 3


class StagedOutputs:
    """The commands and the status topics of a cycle as staged records."""

    def __init__(self, queue: McapQueue, commands: StagedPlan, status: StagedPlan,
                 heads: Sequence[bytes], n_wheels: int, n_trip: int) -> None:
        if len(heads) != N_PARTS or len(status) != 9 or tuple(commands) != status[:2]:
            raise ValueError(f"staged outputs: {N_PARTS} template parts, 9 topics (commands "
                             "first)")
        self._q = queue
        self._plans = (commands, status)
        self._heads = np.frombuffer(b"".join(heads), dtype=np.uint8)
        self._offsets = np.cumsum([0, *map(len, heads)], dtype=np.int64)
        plan = np.zeros(N_PLAN, dtype=np.int64)
        plan[P_N], plan[P_TRIP] = n_wheels, n_trip
        plan[P_CIDS:P_OFFSETS] = status
        plan[P_OFFSETS:] = self._offsets
        #: the constants the kernels take (mcap_kernels.P_*), one argument
        self._plan = plan
        self._sc = np.zeros(S_TRIP + n_trip)
        #: packs the scalars into _sc (struct: what the Python path packs them with)
        self._pack_scalars = struct.Struct(f"={S_TRIP + n_trip}d").pack_into
        self._sc_mv = self._sc.data
        self._cmd_size = commands_size(self._offsets, n_wheels)
        self._status_size = status_size(self._offsets, n_wheels, n_trip, 0)
        #: False once a record differed from the Python path's (never staged again)
        self.active = True
        self._checks = [CHECKED_CYCLES, CHECKED_CYCLES]

    @classmethod
    def for_writer(cls, writer: BagWriter, topics: Sequence[str], heads: Sequence[bytes],
                   n_wheels: int, n_trip: int) -> StagedOutputs | None:
        """On ``writer``'s first nine ``topics`` (the commands first), or None when that bag
        does not frame its messages here."""
        cmd = writer.staged_channels(topics[:2])
        status = writer.staged_channels(topics[:9])
        if cmd is None or status is None:
            return None
        return cls(status[0], cmd[1], status[1], heads, n_wheels, n_trip)

    def commands(self, out: CycleOutput, t_ns: int,
                 expected: Callable[[], tuple[bytes, ...]]) -> bool:
        """Stage the cycle's commands; False (nothing staged) when declined."""
        q = self._q
        if not q.open:
            return False  # (the Python path raises)
        checking = self._checks[0]
        saved = None
        try:
            for _ in range(3):  # (again after making room or reading the chunk's offset)
                if checking:
                    saved = q.state.copy()
                code = stage_commands(q.stage, q.state, q.index, self._heads, self._plan,
                                      t_ns, out.t_s, out.command.torque_nm)
                if code == 0 and not checking:
                    return True  # (the usual case: _done has nothing to do)
                if code >= 0 or (code != BAD_BASE and code != BAD_SPACE):
                    break
                q.settle(code, self._cmd_size, 2)
        except (TypeError, ValueError):  # not the kernel's types
            return False
        return code >= 0 and self._done(0, code, saved, t_ns, expected)

    def status(self, out: CycleOutput, t_ns: int, parts: StatusParts,
               trip: Sequence[float], expected: Callable[[], tuple[bytes, ...]]) -> bool:
        """Stage the commands and the status topics (``parts``: the allocation status's,
        ``trip``: the trip's values); False (nothing staged) when declined."""
        q = self._q
        if not q.open:
            return False  # (the Python path raises)
        prefix, status, saturated, iterations, solve = parts
        e, a, b, m = out.estimate, out.allocation, out.balance, out.mobility
        sc = self._sc
        checking = self._checks[1]
        saved = None
        try:
            # the scalars (S_*) packed by struct as the Python path packs them, in
            # efficiency_values' and mobility_values' order (inline: two calls less;
            # test_replay_stage compares)
            self._pack_scalars(
                self._sc_mv, 0, out.t_s, e.t_s, e.speed_mps, e.speed_var, e.accel_mps2,
                e.accel_var, e.yaw_rate_radps, e.grade_rad,
                b.slip_efficiency, b.driveline_efficiency, b.running_gear_efficiency,
                b.overall_efficiency, b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w,
                b.driveline_loss_w, b.transmission_loss_w, b.output_w, b.engine_w,
                out.consumption_per_km,
                m.p_x, m.p_mu, m.max_traction_n, m.grip_traction_n, m.resistance_n,
                a.total_force_n, a.unallocated_force_n, a.yaw_moment_nm,
                a.unallocated_yaw_moment_nm, solve, a.slip_loss_w, a.driveline_loss_w, a.p_x,
                a.p_mu, *trip)
            for _ in range(3):  # (again after making room or reading the chunk's offset)
                if checking:
                    saved = q.state.copy()
                code = stage_status(
                    q.stage, q.state, q.index, self._heads, self._plan, t_ns, sc,
                    out.command.torque_nm, e.slip, e.slip_var, e.normal_load_n,
                    e.normal_load_var, e.rolling_radius_m, e.friction_utilisation,
                    e.friction_peak, e.friction_peak_var, e.wheel_valid, a.torque_nm,
                    a.force_n, a.slip, a.saturated, prefix, status, saturated, iterations)
                if code == 0 and not checking:
                    return True  # (the usual case: _done has nothing to do)
                if code >= 0 or (code != BAD_BASE and code != BAD_SPACE):
                    break
                q.settle(code, self._status_size + len(prefix) + len(status)
                         + len(saturated), 9)
        except (TypeError, ValueError, struct.error):  # not the kernel's types or sizes
            return False
        return code >= 0 and self._done(1, code, saved, t_ns, expected)

    def _done(self, kind: int, code: int, saved: npt.NDArray[np.int64] | None, t_ns: int,
              expected: Callable[[], tuple[bytes, ...]]) -> bool:
        """After a staged put: while checking, compare it with the Python path's bytes
        (a difference: the put is undone and staging stops); close the chunk it filled."""
        q = self._q
        if saved is not None:
            self._checks[kind] -= 1
            plan = self._plans[kind]
            framed = b"".join(MCAP_MESSAGE.pack(5, 22 + len(d), cid, 0, t_ns, t_ns) + d
                              for cid, d in zip(plan, expected(), strict=True))
            if q.stage[saved[ST_POS]:q.state[ST_POS]].tobytes() != framed:
                q.state[:] = saved
                self.active = False
                return False
        if code == SPLIT:
            q.close_split()
        return True

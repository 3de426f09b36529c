"""The sim's servo torque model on floats (`servo_torque_of`, every physics step) against its numpy
form (`servo_torque`): the same bits for every input, at the limits and beyond them included."""

from __future__ import annotations

import numpy as np

from services.sim.core import servo_constants, servo_torque, servo_torque_of

SEED = 20261221


def test_float_form_gives_the_numpy_forms_bits() -> None:
    rng = np.random.default_rng(SEED)
    n = 6
    for trial in range(2000):
        effort_max = rng.uniform(0.1, 10.0, n)
        velocity_max = rng.uniform(0.5, 12.0, n)
        lower, upper = -rng.uniform(0.1, 3.0, n), rng.uniform(0.1, 3.0, n)
        tau = rng.normal(0, 3 * effort_max)
        v = rng.normal(0, velocity_max)
        q = rng.uniform(lower - 0.2, upper + 0.2)
        if trial % 4 == 0:   # exactly at a limit, at rest, and commands of exactly the stall torque
            k = rng.integers(0, n, 3)
            q[k[0]], v[k[1]], tau[k[2]] = (upper if trial % 8 else lower)[k[0]], 0.0, effort_max[k[2]]
        if trial % 50 == 0:
            tau[rng.integers(0, n)] = np.nan
        want = servo_torque(tau, v, q, effort_max, velocity_max, lower, upper)
        got = np.array(servo_torque_of(tau.tolist(), v.tolist(), q.tolist(),
                                       servo_constants(effort_max, velocity_max, lower, upper)))
        assert got.tobytes() == want.tobytes(), (trial, got, want)


def test_at_a_limit_no_torque_pushes_further() -> None:
    consts = servo_constants(np.array([1.5, 1.5]), np.array([6.0, 6.0]), np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    out = servo_torque_of([1.0, -1.0], [0.0, 0.0], [1.0, 1.0], consts)
    assert out == [0.0, -1.0]   # at the upper limit: the push outwards refused, the pull back given
    out = servo_torque_of([5.0, -5.0], [0.0, 6.0], [0.0, 0.0], consts)
    assert out == [1.5, -1.5]   # the stall torque either way; at the no-load speed full braking is left

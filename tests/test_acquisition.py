"""EI, AEI and LCB against values computed by hand (erf from the math module)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wdn_control.optimize.acquisition import (
    augmented_expected_improvement,
    effective_best,
    expected_improvement,
    lower_confidence_bound,
)

MU = np.array([10.0, 12.0, 9.0, 11.0])
SD = np.array([2.0, 0.5, 1e-9, 1.0])


def _Phi(z):
    return 0.5 * (1 + math.erf(z / math.sqrt(2)))


def _phi(z):
    return math.exp(-z * z / 2) / math.sqrt(2 * math.pi)


def test_ei_by_hand():
    y = 10.5
    got = expected_improvement(MU, SD, y)
    # point 0: d = 0.5, z = 0.25
    assert got[0] == pytest.approx(0.5 * _Phi(0.25) + 2.0 * _phi(0.25), rel=1e-12)
    # point 1: d = -1.5, z = -3
    assert got[1] == pytest.approx(-1.5 * _Phi(-3) + 0.5 * _phi(-3), rel=1e-10)
    assert got[2] == 0.0  # sigma below 1e-6: no improvement expected (mlrMBO)
    assert got[0] == pytest.approx(0.5 * 0.5987063256829237 + 2 * 0.38666811680284924, rel=1e-12)


def test_aei_by_hand():
    y, noise = 10.5, 0.3
    got = augmented_expected_improvement(MU, SD, y, noise)
    z = 0.25
    expect0 = 0.5 * _Phi(z) + 2.0 * _phi(z) * (1 - noise / math.sqrt(noise**2 + 4.0))
    assert got[0] == pytest.approx(expect0, rel=1e-12)
    # no noise: AEI is EI
    np.testing.assert_allclose(augmented_expected_improvement(MU, SD, y, 0.0),
                               expected_improvement(MU, SD, y))
    assert effective_best(MU, SD) == pytest.approx(9.0 + 1e-9)


def test_lcb_by_hand():
    got = lower_confidence_bound(MU, SD, 2.0)
    np.testing.assert_allclose(got, -(MU - 2.0 * SD))
    # LCB values 6, 11, 9, 9: point 0 has the lowest bound
    assert int(np.argmax(got)) == 0 and got[0] == pytest.approx(-6.0)

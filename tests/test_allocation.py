"""Antagonistic allocation (Eq. 12)."""

import numpy as np
import pytest

from control_core import allocate, generalized_force


@pytest.mark.parametrize("force", [[-1.5, 2.0], [0.0, 0.0], [3.0, -0.25], [-2.0, -2.0]])
@pytest.mark.parametrize("pretension", [0.0, 0.5])
def test_eq12_identity_and_no_push(force, pretension):
    result = allocate(np.array(force), pretension=pretension, tension_max=20.0)
    assert np.all(result.tensions >= 0.0)
    np.testing.assert_allclose(generalized_force(result.tensions), force, atol=1e-15)
    np.testing.assert_allclose(result.generalized_force, force, atol=1e-15)
    assert not result.saturated.any()
    # exactly one tendon of each pair carries more than the pretension (or none at zero force)
    extra = result.tensions - pretension
    for i in range(2):
        assert min(extra[i], extra[i + 2]) == pytest.approx(0.0, abs=1e-15)


def test_eq12_as_printed():
    # F_d1 <= 0: tendon 1 pulls -F_d1; F_d2 > 0: tendon 4 pulls F_d2
    np.testing.assert_allclose(allocate(np.array([-1.2, 0.8])).tensions, [1.2, 0.0, 0.0, 0.8])


def test_cap_keeps_sign_and_reports_saturation():
    result = allocate(np.array([-30.0, 4.0]), pretension=1.0, tension_max=10.0)
    np.testing.assert_allclose(result.tensions, [10.0, 1.0, 1.0, 5.0])
    np.testing.assert_allclose(result.generalized_force, [-9.0, 4.0])
    np.testing.assert_array_equal(result.saturated, [True, False])
    assert result.tensions.max() <= 10.0


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf]])
def test_non_finite_force_is_refused(bad):
    with pytest.raises(ValueError, match="not finite"):
        allocate(np.array(bad))


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="pretension"):
        allocate(np.zeros(2), pretension=5.0, tension_max=5.0)
    with pytest.raises(ValueError, match="shape"):
        allocate(np.zeros(3))

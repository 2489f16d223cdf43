"""diagnose's parameter uncertainties (twin.diagnose.fit.parameter_std): the covariance of least squares on
independent samples, and on correlated (low-passed) samples, where each block counts by its autocorrelation
time. Checked against the scatter of the fitted parameters over repeated draws of the noise."""
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from delta_twin.twin.diagnose.fit import autocorrelation_time, parameter_std


def test_the_autocorrelation_time_of_white_noise_is_one_sample_and_of_ar1_its_closed_form():
    """tau = 1 for white noise; for AR(1) with coefficient phi, (1 + phi) / (1 - phi) (9 at phi = 0.8)."""
    rng = np.random.default_rng(3)
    assert autocorrelation_time(rng.normal(size=20_000)) == pytest.approx(1.0, abs=0.1)
    phi, e = 0.8, rng.normal(size=200_000)
    x = np.empty_like(e)
    x[0] = e[0]
    for i in range(1, len(e)):
        x[i] = phi * x[i - 1] + e[i]
    assert autocorrelation_time(x) == pytest.approx((1 + phi) / (1 - phi), rel=0.1)


def test_the_autocorrelation_time_of_smoothed_noise_is_its_kernel_width():
    """White noise smoothed by a Gaussian of s samples: rho_k = exp(-k^2 / 4 s^2), tau = 2 sqrt(pi) s."""
    rng = np.random.default_rng(4)
    s = 6.0
    x = gaussian_filter1d(rng.normal(size=100_000), s)
    assert autocorrelation_time(x) == pytest.approx(2 * np.sqrt(np.pi) * s, rel=0.1)


def _fits(noise, J, draws, rng):
    """Least squares of y = J theta + noise(rng) over many draws: the fitted thetas and each draw's std."""
    thetas, stds = [], []
    for _ in range(draws):
        e, blocks = noise(rng)
        theta, *_ = np.linalg.lstsq(J, e, rcond=None)
        thetas.append(theta)
        stds.append(parameter_std(J, e - J @ theta, np.ones(J.shape[1]), blocks))
    return np.array(thetas), np.array(stds)


def test_independent_samples_give_the_scatter_of_the_fit_and_blocks_do_not_change_that():
    t = np.linspace(0.0, 1.0, 400)
    J = np.column_stack([np.sin(np.pi * t), t**2])
    white = lambda rng: (rng.normal(0.0, 0.3, len(t)), [slice(0, 200), slice(200, 400)])   # noqa: E731
    thetas, stds = _fits(white, J, 800, np.random.default_rng(5))
    scatter = thetas.std(axis=0)
    assert np.median(stds, axis=0) == pytest.approx(scatter, rel=0.1)
    e = np.random.default_rng(6).normal(0.0, 0.3, len(t))
    plain = parameter_std(J, e, np.ones(2))
    assert parameter_std(J, e, np.ones(2), [slice(0, 200), slice(200, 400)]) == pytest.approx(plain, rel=0.2)


def test_low_passed_noise_is_counted_by_its_correlation_not_sample_by_sample():
    """Two blocks (say a torque and a position) of white noise low-passed over ~8 samples, of different levels: the
    plain formula is 2-5x too small (it counts 600 samples as independent; measured 0.42x, 0.20x); the blocks' form gives the scatter."""
    n = 300
    t = np.linspace(0.0, 0.2, n)
    shape = np.sin(np.pi * t / 0.2) ** 2
    J = np.concatenate([np.column_stack([shape, np.zeros(n)]), np.column_stack([0.5 * shape, t / 0.2])])
    blocks = [slice(0, n), slice(n, 2 * n)]

    def lowpassed(rng):
        return np.concatenate([gaussian_filter1d(rng.normal(0, 1.0, n), 4.0),
                               gaussian_filter1d(rng.normal(0, 3.0, n), 4.0)]), blocks

    thetas, stds = _fits(lowpassed, J, 800, np.random.default_rng(7))
    scatter = thetas.std(axis=0)
    assert np.median(stds, axis=0) == pytest.approx(scatter, rel=0.2)
    naive = np.median([parameter_std(J, lowpassed(np.random.default_rng(s))[0], np.ones(2)) for s in range(50)],
                      axis=0)
    assert np.all(naive < 0.5 * scatter)

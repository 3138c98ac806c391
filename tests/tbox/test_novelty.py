"""The novelty threshold rule: a low quantile of known-class log-likelihoods."""

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.tbox.novelty import novelty_threshold_from_training


def test_threshold_is_the_low_quantile_of_training_loglik():
    # 1..100, q = 0.05: numpy's linear rule puts it at 1 + 0.05 * 99 = 5.95
    assert novelty_threshold_from_training(np.arange(1.0, 101.0)) == pytest.approx(5.95)
    # sorted [-50, -40, -30, -20, -10], q = 0.25 -> position 1 -> -40
    assert novelty_threshold_from_training([-10.0, -20.0, -30.0, -40.0, -50.0], quantile=0.25) == -40.0
    # the share of training values flagged novel (strictly below) is about q
    x = np.random.default_rng(1).normal(-500, 50, 10_000)
    t = novelty_threshold_from_training(x, quantile=0.1)
    assert abs((x < t).mean() - 0.1) < 0.001


@pytest.mark.parametrize("bad, q", [([1.0], 0.05), ([[1.0, 2.0]], 0.05), ([1.0, np.nan, 2.0], 0.05),
                                    ([1.0, 2.0], 0.0), ([1.0, 2.0], 1.0), ([1.0, -np.inf], 0.5)])
def test_threshold_rejects_bad_input(bad, q):
    with pytest.raises(InvalidInputError):
        novelty_threshold_from_training(bad, quantile=q)

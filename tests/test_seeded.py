"""common/seeded.py: one seeded draw, the very double numpy's default_rng gives."""

import numpy as np
import pytest

from qpdrake.common.seeded import compiled_uniform
from qpdrake.model.params import ParameterError
from qpdrake.model.truth import TruthSettings


def _cases():
    rng = np.random.default_rng(0)
    edges = [(0,), (0, 0), (0, 1), (1, 0), (5, 2, 0), (2**32 - 1, 2**32), (2**32, 5),
             (2**40 + 3, 7, 9), (999999, 2, 31999), (2**63 - 1, 2**63 - 1, 2**63 - 1)]
    drawn = [tuple(int(v) for v in rng.integers(0, 2**int(rng.integers(1, 63)),
                                                 size=int(rng.integers(1, 4))))
             for _ in range(2000)]
    return edges + drawn


def test_uniform_is_numpys_default_rng_draw_bit_for_bit():
    f = compiled_uniform()
    for c in _cases():
        expected = np.random.default_rng(list(c)).random()
        assert f(len(c), *(list(c) + [0] * (3 - len(c)))) == expected, c
    # and it is a draw: the engine's loss decisions come out at their rate
    draws = np.array([f(2, 7, k, 0) for k in range(20000)])
    assert abs((draws < 0.1).mean() - 0.1) < 0.01 and 0 <= draws.min() and draws.max() < 1


def test_a_negative_seed_is_refused_by_name():
    for seed in (-1, 2**53):
        with pytest.raises(ParameterError, match=r"truth\.seed: must be a non-negative integer"):
            TruthSettings(seed=seed).validate(2)
    with pytest.raises(ParameterError, match=r"truth\.wind\.seed: must be a non-negative"):
        TruthSettings(wind=TruthSettings().wind.__class__(seed=-3)).validate(2)

"""BatchMRG on a BatchDFN with per-cell parameters: each cell's search is the single MRG's
on that cell's own model, bit for bit (BatchLMRG's twin test is in test_batch_lmrg.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_batch_governors import same_result
from test_batch_lmrg import spread_batch

from governors import MRG
from governors.batch import BatchMRG


@pytest.mark.parametrize("min_batch", [1, 2])
def test_batch_mrg_with_per_cell_parameters_equals_single_mrgs_on_each_cells_model(min_batch):
    n = 4
    bm = spread_batch(n)
    models = [bm.model_of(i) for i in range(n)]
    batch = BatchMRG(bm, min_batch=min_batch)
    assert batch.n_cells == n and batch.model is models[0]
    singles = [MRG(m) for m in models]
    states = [m.initial_state(soc=s) for m, s in zip(models, (0.5, 0.6, 0.55, 0.7), strict=True)]
    refs = [-1000.0, -670.0, -1000.0, 0.0]
    for _call in range(3):
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        for a, b in zip(got, want, strict=True):
            same_result(a, b)
        assert any(r.beta < 1.0 for r in got)
        states = [r.steps[0][0] for r in got]
    # the spread changes the answer: one SOC, one 15C reference, three models
    betas = [MRG(m)(m.initial_state(soc=0.5), -1000.0).beta for m in models[:3]]
    assert len(set(np.round(betas, 6))) == 3 and max(betas) - min(betas) > 0.01
    with pytest.raises(ValueError, match="state"):  # a state of cell 0's model in cell 2
        batch([states[0]] * n, refs)
    with pytest.raises(ValueError, match="n_cells"):
        BatchMRG(bm, 2)

"""Evaluation against ground truth (torch_constraints.evaluation): the metrics of eqs. 14-16 as
computed by hand, logged to the model's run, and the checks of the truth given."""

import pytest
from helpers import events

import torch_constraints as tc


def test_evaluate_matches_hand_computed_metrics_and_logs_them(limit_cycle_data, tmp_path):
    train, test = limit_cycle_data
    model = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="ev")
    out = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns, log_dir=True)
    Nl = model.projection(test.X)
    assert out["rank"] == 1
    assert float(out["NPPE"]) == pytest.approx(float(tc.nppe(test.N, Nl, test.pi, test.U)), rel=1e-12)
    assert float(out["NPOE"]) == pytest.approx(
        float(tc.npoe(Nl, test.u_ns, test.U - test.u_ns, test.U)), rel=1e-12
    )
    assert float(out["NNCE"]) == pytest.approx(
        float(tc.nnce(test.u_ns, model.null_space_component(test.X), test.U)), rel=1e-12
    )
    # eq. (10) per point in units of mean ||u||^2, by hand: ||(I - N)u_ns||^2 + ||N u_ts||^2
    u = model.null_space_component(test.X)
    r = test.U - u
    e8 = (u - (Nl @ u[..., None]).squeeze(-1)).square().sum()
    e9 = (Nl @ r[..., None]).squeeze(-1).square().sum()
    by_hand = (e8 + e9) / test.U.square().sum()
    assert float(out["eq10"]) == pytest.approx(float(by_hand), rel=1e-10)
    ea = events(model.run_dir)
    for k in ("NPPE", "NPOE", "NNCE"):  # also the HParams metrics training declared
        # the latest step (event files written in one second may be read in any order)
        latest = max(ea.Scalars(f"hparam/{k}"), key=lambda e: e.step)
        assert latest.step == 1 and latest.value == pytest.approx(float(out[k]), rel=1e-6)
    for k in ("NPPE", "NPOE", "NNCE", "eq10"):
        assert ea.Scalars(f"eval/{k}")[0].value == pytest.approx(float(out[k]), rel=1e-6)
    assert "figures/field_vs_truth" in ea.Tags()["images"]
    # only what the truth allows; bad truth is refused by name
    assert set(tc.evaluate(model, test.X, test.U)) == {"rank", "eq10"}  # eq10 needs no truth
    with pytest.raises(ValueError, match="both N and pi"):
        tc.evaluate(model, test.X, test.U, N=test.N)
    with pytest.raises(ValueError, match="u_ns must have shape"):
        tc.evaluate(model, test.X, test.U, u_ns=test.u_ns[:10])
    with pytest.raises(ValueError, match="log_dir=True"):
        plain = tc.learn_constraints(train.X, train.U, max_rank=1)
        tc.evaluate(plain, test.X, test.U, u_ns=test.u_ns, log_dir=True)

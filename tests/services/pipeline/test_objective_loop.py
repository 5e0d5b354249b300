"""The whole loop on a small generated pit under both objectives: the predictor ranks the plans
as their reconstructions do (slow: three renders, reconstructions and evaluations)."""

from __future__ import annotations

import pytest

from services.pipeline import objectives

#: A generated pit small enough for a few minutes of loop (596 images in all), of a seed
#: above the fitted ones (the calibration fits seeds below 100, scenarios/campaigns/).
PIT_SEED = 107


@pytest.mark.slow
@pytest.mark.timeout(1800)  # three whole loops: 232 s alone, past the default 300 s under load
def test_the_predictor_ranks_the_plans_as_their_models_do(tmp_path):
    """Routing for each objective and a random plan: the plan the predictor ranks higher
    builds the better model, each predicted coverage lies within 10 points of the
    reconstructed one, and routing for the model objective builds the best of the three."""
    from planner.model.evaluate import EvalParams
    from planner.model.reconstruct import ReconstructParams
    from services.pipeline.generated_pits import generated_scenario, write_scenario
    from services.pipeline.model_loop import intrinsics_of
    from services.pipeline.model_table import predict_plan, reference_plan, run_loop, solver_plan
    from services.pipeline.prepare import prepare

    path = write_scenario(generated_scenario(PIT_SEED), tmp_path / "pit.toml")
    prep = prepare(path, cache_dir=tmp_path / "cache")
    model = objectives.objective("model")
    plans = [solver_plan(prep, "routing", 10.0, 0, objective=objectives.objective("optwind")),
             solver_plan(prep, "routing", 10.0, 0, objective=model)]
    plans.append(reference_plan(prep, "random", max(len(p.images) for p in plans), 0))
    rparams = ReconstructParams(focal_px=intrinsics_of(prep.scenario).focal_px)
    got = {}
    for plan in plans:
        row = run_loop(prep, plan, tmp_path / "out", cache_dir=tmp_path / "cache",
                       reconstruct_params=rparams, eval_params=EvalParams())
        got[plan.label] = (predict_plan(prep, plan, objectives.recon_params()).coverage_pct,
                           float(row.get("coverage_achievable_pct", 0.0)))
    print(got)
    for label, (pred, rec) in got.items():
        assert abs(pred - rec) <= 10.0, (label, pred, rec)
    by_pred = sorted(got, key=lambda k: got[k][0])
    by_rec = sorted(got, key=lambda k: got[k][1])
    assert by_pred == by_rec, got
    assert by_rec[-1] == "routing-model", got

"""What optuna-dashboard 0.21 shows of a capfloor study: read through the dashboard's own WSGI app.

The dashboard takes feasibility only from the ``constraints`` list a sampler's ``constraints_func``
writes, and its best trial is the lowest value among complete trials, feasible or not; these tests
read both from the dashboard's API (``optuna_dashboard.wsgi``, the app its server runs), not from our
attributes.
"""

from __future__ import annotations

import io
import json
import math
from wsgiref.util import setup_testing_defaults

import pytest

from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import OracleBackend, Search, open_storage

optuna_dashboard = pytest.importorskip("optuna_dashboard")


def _get(app, path: str) -> dict:
    environ: dict = {}
    setup_testing_defaults(environ)
    environ.update(PATH_INFO=path, REQUEST_METHOD="GET", QUERY_STRING="", **{"wsgi.input": io.BytesIO()})
    status: list[str] = []
    body = b"".join(app(environ, lambda s, headers, exc_info=None: status.append(s)))
    assert status[0].startswith("200"), (path, status, body[:200])
    return json.loads(body)


def _study_detail(journal) -> dict:
    # A fresh storage on the journal file, as `optuna-dashboard runs/<study>/study.journal` opens it.
    app = optuna_dashboard.wsgi(open_storage(str(journal), journal.parent))
    (study,) = _get(app, "/api/studies")["study_summaries"]
    return _get(app, f"/api/studies/{study['study_id']}")


def _attrs(trial: dict) -> dict:
    return {a["key"]: a["value"] for a in trial["user_attrs"]}


def test_dashboard_shows_failed_candidates_infeasible_and_the_floor_as_best_trial(tmp_path):
    # Success jumps from 30% to 100% between 1.00e5 and 1.01e5 parameters: the floor is just above.
    curve = ((1e4, 0.3), (1.0e5, 0.3), (1.01e5, 1.0), (1e7, 1.0))
    cfg = StudyConfig(
        name="dash",
        tasks="oracle",
        target=0.9,
        space=SpaceConfig(base="oracle", width=(math.sqrt(0.1), math.sqrt(100))),
        eval=EvalBudget(batch_inits=1, max_inits=20),
        decision=DecisionConfig(indifference=0.05, seeds=2, resolution=1.25),
    )
    journal = tmp_path / "study.journal"
    search = Search(
        cfg,
        OracleBackend(curve=curve, base_params=1e5, seed_sd=0.0),
        tmp_path,
        open_storage(str(journal), tmp_path),
    )
    state = search.work()
    assert state.done and state.floor is not None

    detail = _study_detail(journal)
    trials = detail["trials"]
    assert trials and all(t["state"] == "Complete" for t in trials)
    infeasible = [t for t in trials if any(c > 0 for c in t["constraints"])]
    feasible = [t for t in trials if t["constraints"] and all(c <= 0 for c in t["constraints"])]
    assert len(infeasible) + len(feasible) == len(trials)  # every trial carries its constraint
    # the dashboard's infeasible trials are exactly the candidates the sequential test failed
    assert {t["number"] for t in infeasible} == {
        t["number"] for t in trials if _attrs(t)["verdict"] == "fail"
    }
    assert infeasible, "the bracket needs a failing candidate below the floor"
    # the best trial the dashboard shows is a training of the floor, not the smaller failures: any of
    # its trials, the first evaluation of a seed stopped early too (an ``extend`` trial took it further)
    keys = {r.key for r in state.floor.records}
    floor_numbers = {r.number for r in search.records() if r.key in keys}
    assert [t["number"] for t in detail["best_trials"]][:1] and detail["best_trials"][0][
        "number"
    ] in floor_numbers
    assert int(_attrs(detail["best_trials"][0])["params"]) == state.floor.params

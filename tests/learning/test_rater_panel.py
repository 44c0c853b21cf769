"""A panel of synthetic raters (app/learning/rater_panel.py), alone and in the study."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
import pytest

from app.learning import raters
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import SimulatedTrial
from app.learning.protocol import ProtocolConfig, RaterNoise
from app.learning.rater_panel import PanelRater, parse_panel, raters_of
from app.learning.study import HandoverStudy
from app.learning.study_record import study_records_as_dicts
from bench.experiment import flagged_at, parameter_space

TRUTH = raters.SyntheticRater(utility=lambda outcome: float(outcome["u"]), always_score=True)


def test_a_panel_is_read_from_json_and_bad_ones_are_refused_by_name(tmp_path: Any) -> None:
    spec = '[{"name": "ann"}, {"name": "kim", "compare_noise": 1.5, "scale": [5, 8]}]'
    ann, kim = parse_panel(spec)
    assert (ann.compare_noise, kim.compare_noise, kim.scale) == (0.4, 1.5, (5, 8))
    path = tmp_path / "panel.json"
    path.write_text(json.dumps([{"name": "bo", "random": True}]))
    assert parse_panel(str(path)) == [PanelRater("bo", random=True)]
    for bad, reason in (
        ("not json", "cannot read 'not json'"),
        ("x" * 400, "cannot read"),
        ("[not json", "JSON list"),
        ("[]", "non-empty"),
        ('[{"name": "a", "noise": 1}]', "unknown field"),
        ('[{"name": "a"}, {"name": "a"}]', "must differ"),
        ('[{"name": "a", "scale": [8, 5]}]', "scale must be"),
        ('[{"name": "a", "compare_noise": -1}]', "compare_noise must be"),
    ):
        with pytest.raises(ValueError, match=reason):
            parse_panel(bad)


def test_scale_use_and_offset_map_the_truthful_score() -> None:
    """A rater who uses 5-8 maps 1 → 5 and 10 → 8 (linearly, rounded); an offset of +1
    moves its scores up within its scale."""
    exact = dataclasses.replace(TRUTH, score_noise=0.0)
    narrow = PanelRater("n", score_noise=0.0, scale=(5, 8))
    lifted = PanelRater("l", score_noise=0.0, score_offset=1.0)
    rng = np.random.default_rng(0)
    scores = [narrow.score(exact, {"u": u}, rng) for u in (1.0, 4.0, 7.0, 10.0)]
    assert scores == [5, 6, 7, 8]
    assert [lifted.score(exact, {"u": u}, rng) for u in (3.0, 10.0)] == [4, 10]


def test_a_random_clicker_ignores_what_it_was_shown() -> None:
    clicker = PanelRater("c", random=True)
    rng = np.random.default_rng(1)
    answers = [clicker.compare(TRUTH, {"u": 9.0}, {"u": 1.0}, rng) for _ in range(400)]
    assert set(answers) == {"a", "b"}
    assert 0.42 < answers.count("a") / 400 < 0.58  # a fair coin, though a is far better
    assert {clicker.score(TRUTH, {"u": 9.0}, rng) for _ in range(200)} == set(range(1, 11))
    panel = [PanelRater("x"), clicker]
    assert [[r.name for r in raters_of(panel, i, 1)] for i in range(4)] == [["x"], ["c"]] * 2


def test_k_raters_take_each_trial_in_turn_and_every_one_its_share() -> None:
    """raters_of: trial i goes to panel[(i·k + r) mod n], r < k: k different raters a
    trial, and over n trials each rater answers k of them; k outside 1..n is refused."""
    panel = [PanelRater(name) for name in "abcde"]
    taken = [[r.name for r in raters_of(panel, i, 2)] for i in range(5)]
    assert taken == [["a", "b"], ["c", "d"], ["e", "a"], ["b", "c"], ["d", "e"]]
    for name in "abcde":
        assert sum(name in names for names in taken) == 2
    for k in (0, 6):
        with pytest.raises(ValueError, match="between 1 and the panel's 5 raters"):
            raters_of(panel, 0, k)


def _analytic_study(
    panel: list[PanelRater], rater_noise: RaterNoise = "shared", raters_per_trial: int = 1
) -> HandoverStudy:
    """A study (40 initial trials, batches of 10) on an analytic utility of ω, its feedback
    from `panel`."""
    space = parameter_space()

    def analytic(context_m_per_s: float, policy: Any, seed: int) -> SimulatedTrial:
        omega = policy(context_m_per_s)
        x = (omega - space.low) / (space.high - space.low)
        u = 10.0 - 10.0 * float(np.sum((x - 0.7) ** 2))
        return SimulatedTrial(
            omega=omega, context_estimated_m_per_s=None, metrics={"success": True, "u": u}
        )

    config = ProtocolConfig(
        n_initial_trials=40, batch_size=10, n_artificial=100, restarts=0, rater_noise=rater_noise
    )
    return HandoverStudy(
        space,
        analytic,
        seed=3,
        rater=TRUTH,
        config=config,
        evaluation=EvaluationConfig(seeds=(1,)),
        panel=panel,
        raters_per_trial=raters_per_trial,
    )


def _attentive_and_clicker(trials: int, rater_noise: RaterNoise) -> HandoverStudy:
    """A study of `trials` trials answered in turn by an attentive rater and a random
    clicker, with `rater_noise`."""
    study = _analytic_study(
        [PanelRater("attentive", compare_noise=0.2), PanelRater("clicker", random=True)],
        rater_noise,
    )
    list(study.run(trials))
    return study


def test_with_two_raters_a_trial_every_trial_is_answered_by_both_of_its_raters() -> None:
    """raters_per_trial = 2 of three: each trial's comparison and score come from the two
    raters raters_of names, asked the same queries, each with draws of its own (two exact
    raters agree on every answer; two noisy ones do not); one rater needs no panel, two do."""
    exact = [PanelRater(n, compare_noise=0.0, score_noise=0.0, tie_threshold=0.0) for n in "xyz"]
    noisy = [PanelRater(n, compare_noise=1.5, score_noise=1.5) for n in "xyz"]
    answers = {}
    for label, panel in (("exact", exact), ("noisy", noisy)):
        study = _analytic_study(panel, raters_per_trial=2)
        list(study.run(40))
        for trial in range(1, 40):
            given = [p for p in study.preferences if p.b == trial]
            assert [p.rater for p in given] == [r.name for r in raters_of(panel, trial, 2)]
            assert given[0].a == given[1].a  # the same partner for both
            scored = [s.rater for s in study.scores if s.trial == trial]
            assert scored == [r.name for r in raters_of(panel, trial, 2)]  # always_score
        answers[label] = [
            (p.answer, q.answer)
            for p, q in zip(study.preferences[::2], study.preferences[1::2], strict=True)
        ]
    assert all(a == b for a, b in answers["exact"])
    assert any(a != b for a, b in answers["noisy"])
    with pytest.raises(ValueError, match="needs a panel"):
        HandoverStudy(parameter_space(), lambda *_: None, seed=0, raters_per_trial=2)  # type: ignore[arg-type, return-value]


def test_in_the_study_a_clicker_in_the_panel_gets_the_larger_noise_scale() -> None:
    """Two raters in turn, one attentive and one clicking at random, with a noise scale per
    rater: every answer names its rater, and the last refit fits the clicker the larger κ."""
    study = _attentive_and_clicker(50, "per_rater")
    assert {p.rater for p in study.preferences} == {"attentive", "clicker"}
    assert all(p.rater == ("attentive" if p.b % 2 == 0 else "clicker") for p in study.preferences)
    assert study.last_refit is not None
    kappa = study.last_refit.noise_by_rater
    assert kappa["clicker"] >= 3.0 * kappa["attentive"]
    # the update's record: the refit's κ by name, and the answers each had given by then
    # (the initial 40 trials' feedback); the initial record has neither
    first, update = study.records
    assert first.rater_noise_scales == {} and first.rater_answers == {}
    assert update.rater_noise_scales == {str(r): k for r, k in kappa.items()}
    for name in ("attentive", "clicker"):
        given = sum(p.rater == name and p.b < 40 for p in study.preferences) + sum(
            s.rater == name and s.trial < 40 for s in study.scores
        )
        assert update.rater_answers[name] == given > 0
    records = study_records_as_dicts(study.records)
    assert flagged_at(records, "clicker") == update.rater_answers["clicker"]  # κ ≥ 3 here
    assert flagged_at(records, "attentive") is None


def test_in_the_study_a_noise_scale_per_kind_is_fitted_recorded_and_flagged() -> None:
    """The same panel with two noise scales per rater: the last refit fits the clicker's
    scores at least 3 times the attentive rater's κ (consecutive comparisons, of nearly
    equal trials, tell the two apart far less: their κ are left unasserted); the update's
    record keeps both kinds by name, and the clicker is flagged, by its scores, at the
    answers it had given by then."""
    study = _attentive_and_clicker(50, "per_rater_and_kind")
    last = study.last_refit
    assert last is not None and last.hyp.rater_noise_by_kind
    compare, score = last.noise_by_rater, last.score_noise_by_rater
    assert set(compare) == set(score) == {"attentive", "clicker"}
    assert score["clicker"] >= 3.0 * score["attentive"] and score["clicker"] >= 3.0
    for kind in (compare, score):  # each kind relative to the others': geometric mean 1
        assert kind["clicker"] * kind["attentive"] == pytest.approx(1.0)
    update = study.records[1]
    assert update.rater_noise_scales == {str(r): k for r, k in compare.items()}
    assert update.rater_score_noise_scales == {str(r): k for r, k in score.items()}
    assert update.rater_score_noise_scales["clicker"] >= 3.0  # the kind that flags it
    records = study_records_as_dicts(study.records)
    assert flagged_at(records, "clicker") == update.rater_answers["clicker"]
    assert flagged_at(records, "attentive") is None

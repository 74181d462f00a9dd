"""The smoke version of the learned quality: teacher data from a few simulated scenes, a short
training that lowers the loss, saved weights that load and rank; and the shipped model in the
planner."""

import numpy as np
import pytest

from boxgrasp import plan
from boxgrasp.box import Box
from boxgrasp.hypotheses import generate as hypotheses_of
from boxgrasp.hypotheses import join
from boxgrasp.quality import QualityModel, shipped
from boxgrasp.ranking import CONTEXT, TAPER_LIMIT, pad_taper, pincher_first
from boxgrasp.teacher.clouds import view_cloud
from boxgrasp.teacher.dataset import PRESHAPES, contexts_again, generate, load, supervise
from boxgrasp.teacher.evaluate import EMPTY, evaluate, mean_interval, planner_choices, roc_auc
from boxgrasp.teacher.objects import catalogue, confirmation, is_validation
from boxgrasp.teacher.train import HIDDEN, folds, train

import shapes


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    out = tmp_path_factory.mktemp("teacher")
    summary = generate(["block", "L", "can"], [0, 1], out, workers=1)
    return out, summary


def test_generation_writes_well_formed_labels(teacher):
    out, summary = teacher
    assert summary["scenes"] == 6 and summary["grasps"] > 20
    assert 0 < summary["offered_by_default"] < summary["grasps"]
    data = load(out)
    count = len(data["success"])
    assert data["features"].shape == (count, 228) and np.isfinite(data["features"]).all()
    assert data["context"].shape == (count, len(CONTEXT)) and np.isfinite(data["context"]).all()
    column = dict(zip(CONTEXT, data["context"].T, strict=True))
    # Small objects on a table: the grasp near them, above the table, within their size.
    assert (np.abs(column["approach_up"]) <= 1 + 1e-9).all()
    assert (column["height"] > -0.01).all() and (column["height"] < 0.2).all()
    assert (column["object_0"] >= column["object_1"]).all()
    assert (column["object_1"] >= column["object_2"]).all()
    assert (column["centroid_closing"] <= column["object_0"]).all()
    assert (column["grip"] >= 0).all() and (column["grip"] > 0).any()
    assert set(np.unique(column["edge_part"])) <= {0.0, 1.0}
    assert (column["taper"] >= 0).all() and (column["taper"] > 0).any()
    for label in ("force_closure", "success"):
        assert set(np.unique(data[label])) <= {0.0, 1.0}
    assert (data["vol"] >= 0).all()
    assert np.array_equal(data["force_closure"], (data["eps"] > 0).astype(float))
    assert set(np.unique(data["preshape"])) == {0, 1}  # both pre-shapes labelled
    # The teacher sees both outcomes: some grasps hold, some do not.
    assert 0 < data["success"].mean() < 1 and 0 < data["force_closure"].mean() < 1


def test_generation_resumes_and_gives_held_out_objects_their_own_seeds(teacher):
    out, _ = teacher
    # Every scene asked for is there already, and the held-out object is given no seeds.
    summary = generate(["block", "random/010"], [0, 1], out, validation_seeds=[])
    assert summary["new_scenes"] == 0 and summary["scenes"] == 6
    # Resumable: nothing left to do the second time.
    assert generate(["block", "L", "can"], [0, 1], out, workers=1)["new_scenes"] == 0


def test_stored_scenes_get_a_new_context_entry_without_executing_again(teacher, tmp_path):
    """Data made before a context entry was added: each scene planned again, nothing
    executed, its rows matched to the stored ones get the entry; the labels and the other
    columns stay as stored, and a scene whose rows do not come back is left alone."""
    out, _ = teacher
    source = sorted(out.glob("L-*.npz"))[0]
    with np.load(source) as stored:
        full = {k: stored[k] for k in stored.files}
    (tmp_path / "hand.txt").write_text("panda\n")
    older = tmp_path / source.name
    np.savez_compressed(older, **(full | {"context": full["context"][:, :-1]}))
    broken = tmp_path / source.name.replace("L-", "can-")  # another object's rows
    np.savez_compressed(broken, **(full | {"context": full["context"][:, :-1]}))
    summary = contexts_again(tmp_path, workers=1)
    assert summary["scenes"] == 2 and summary["redone"] == 1
    assert [f["object"] for f in summary["failed"]] == ["can"]
    assert "not the stored ones" in summary["failed"][0]["why"]
    with np.load(older) as again:
        assert {k: again[k].tolist() for k in again.files} == {k: v.tolist()
                                                               for k, v in full.items()}
    with np.load(broken) as left:
        assert left["context"].shape[1] == len(CONTEXT) - 1
    assert contexts_again(tmp_path, workers=1)["scenes"] == 1  # only the one left


def test_a_scene_that_hangs_crashes_or_raises_costs_only_itself(tmp_path):
    """The teacher's workers: a job asleep past the time limit is stopped, one that raises
    or kills its process is reported, and every other job is still done, by fresh workers
    where one was lost. A real scene past its limit is listed unfinished, no file is written
    for it, and the next run tries it again."""
    import jobs

    asked = [("quick", 0), ("hang", 0), ("boom", 1), ("die", 2), ("quick", 3), ("quick", 4)]
    ended = {job: (status, result)
             for job, status, result in supervise(asked, jobs.run, workers=2, timeout=3,
                                                  poll=0.1)}
    assert set(ended) == set(asked)
    assert ended[("hang", 0)][0] == "timed_out" and "3 s" in ended[("hang", 0)][1]
    assert ended[("boom", 1)] == ("error", "ValueError: boom at seed 1")
    assert ended[("die", 2)] == ("crashed", "the worker exited with 3")
    quick = [ended[("quick", s)] for s in (0, 3, 4)]
    assert all(status == "done" for status, _ in quick)
    assert [r[:2] for _, r in quick] == [("quick", 0), ("quick", 3), ("quick", 4)]
    # A scene (a pybullet world, the planner, every grasp executed) takes more than 0.5 s.
    summary = generate(["block"], [7], tmp_path, workers=1, scene_timeout=0.5)
    assert summary["unfinished"] == [{"object": "block", "seed": 7, "status": "timed_out",
                                      "why": "stopped after 0.5 s"}]
    assert summary["new_scenes"] == 0 and not list(tmp_path.glob("*.npz"))
    summary = generate(["block"], [7], tmp_path, workers=1)
    assert summary["unfinished"] == [] and summary["new_scenes"] == 1 and summary["scenes"] == 1


@pytest.mark.parametrize("variant", ["paper", "preshape"])
def test_training_lowers_the_loss_and_the_weights_load_and_rank(teacher, tmp_path, variant):
    out, _ = teacher
    model, curve = train(out, variant=variant, epochs=150, patience=150)
    assert curve[-1] < 0.7 * curve[0]
    path = tmp_path / "quality.npz"
    model.save(path)
    loaded = QualityModel.load(path)
    assert loaded.outputs == model.outputs and loaded.version == model.version
    data = load(out)
    expected = {"eps", "vol", "force_closure"} | ({"success"} if variant == "preshape" else set())
    for preshape in PRESHAPES:
        scores = loaded.predict(data["features"], preshape)
        assert set(scores) == expected
        assert all(s.shape == (len(data["success"]),) and np.isfinite(s).all()
                   for s in scores.values())
        assert ((scores["force_closure"] > 0) & (scores["force_closure"] < 1)).all()
        assert (scores["vol"] >= 0).all()
    if variant == "preshape":
        assert loaded.preshapes == PRESHAPES
        with pytest.raises(ValueError, match="pre-shapes backup, pincher"):
            loaded.predict(data["features"], None)
    result = evaluate(out, loaded, validation=None)
    for preshape in PRESHAPES:
        row = result[preshape]
        assert 0 <= row["random"] <= row["oracle"] <= 1
        assert 0 <= row["top1_vol"] <= row["oracle"]


def test_a_model_trained_with_the_context_reads_it_and_plans_with_it(teacher, tmp_path,
                                                                     monkeypatch):
    from boxgrasp import quality

    out, _ = teacher
    model, curve = train(out, epochs=100, patience=100, context=True)
    assert model.context == CONTEXT and model.w1.shape[0] == 228 + len(CONTEXT)
    path = tmp_path / "quality.npz"
    model.save(path)
    loaded = QualityModel.load(path)
    assert loaded.context == CONTEXT
    data = load(out)
    with pytest.raises(ValueError, match="context features"):
        loaded.predict(data["features"], "backup")
    scores = loaded.predict(data["features"], "backup", context=data["context"])
    assert np.isfinite(scores["success"]).all()
    # The context changes the scores: the same face grid, the object's centroid moved.
    moved = data["context"].copy()
    moved[:, 0] += 0.05
    assert not np.allclose(loaded.predict(data["features"], "backup", context=moved)["success"],
                           scores["success"])
    # The planner gives the model its context.
    monkeypatch.setitem(quality.SHIPPED_BY_HAND, "parallel_jaw", path)
    quality.shipped.cache_clear()
    try:
        result = plan(shapes.cloud("T", n=4000, seed=1), up=[0, 0, 1])
        assert result.versions["model"] == model.version and result.pregrasps
        assert result._context.shape == (len(result.pregrasps), len(CONTEXT))
    finally:
        quality.shipped.cache_clear()


def test_a_model_trained_with_fewer_context_features_reads_its_own_by_name():
    """A context feature added to the planner goes last; a model trained before it (here:
    without the edge-part flag) takes its own columns from the planner's rows by name, and
    a model that reads a feature the rows lack is refused with its name."""
    rng = np.random.default_rng(2)
    older = CONTEXT[:-1]
    inputs = 228 + len(older)
    model = QualityModel(rng.normal(size=(inputs, 4)), rng.normal(size=4),
                         rng.normal(size=(4, 3)), rng.normal(size=3), np.zeros(inputs),
                         np.ones(inputs), 1.0, "older", context=older)
    features = rng.normal(size=(5, 228))
    rows = rng.normal(size=(5, len(CONTEXT)))
    np.testing.assert_array_equal(model.raw(features, rows, CONTEXT),
                                  model.raw(features, rows[:, :-1]))
    shuffled = CONTEXT[::-1]
    np.testing.assert_array_equal(model.raw(features, rows[:, ::-1], shuffled),
                                  model.raw(features, rows[:, :-1]))
    with pytest.raises(ValueError, match="centroid_along"):
        model.raw(features, rows[:, 1:], CONTEXT[1:])
    with pytest.raises(ValueError, match=f"reads {len(older)} context"):
        model.raw(features, rows)  # unnamed rows must be exactly the model's own


def test_the_planners_own_first_choice_is_found_among_the_labelled_rows(teacher):
    """Re-rendered from its seed, each scene gives the planner the depth image the teacher
    saw, so the planner's first pre-grasp is one of the scene's labelled rows."""
    out, _ = teacher
    choices = planner_choices(out, validation=None)
    assert len(choices) == 6
    answers = [a for scene in choices.values() for planner in scene.values()
               for a in planner.values()]
    assert len(answers) == 24 and set(answers) <= {EMPTY, 0.0, 1.0}  # no NaN: all matched
    for scene in choices.values():  # the fallback only answers where the paper's rule does not
        for preshape in PRESHAPES:
            if scene["planner_strict"][preshape] != EMPTY:
                assert scene["planner"][preshape] == scene["planner_strict"][preshape]
    result = evaluate(out, shipped(), validation=None, planner=choices)
    for preshape in PRESHAPES:
        row = result[preshape]
        assert row["planner_unmatched"] == 0 and 0 <= row["planner_strict_empty"] <= row["scenes"]
        assert row["planner_empty"] <= row["planner_strict_empty"]
        assert 0 <= row["top1_planner_strict"] <= row["top1_planner"] <= row["oracle"]
        assert row["planner_gain"] == pytest.approx(row["top1_planner"] - row["random"])


def test_early_stopping_holds_back_whole_training_objects(teacher):
    out, _ = teacher
    data = load(out)
    masks = folds(data, 5, seed=0)
    assert len(masks) == 3  # three objects: a fold each, two left empty
    assert np.array_equal(np.sum(masks, axis=0), np.ones(len(data["success"])))  # a partition
    for mask in masks:  # every row of an object in the same fold
        assert len(np.unique(data["object"][mask])) == 1
        assert not np.isin(data["object"][~mask], data["object"][mask]).any()


def test_an_ensemble_is_one_network_averaging_its_members(teacher):
    out, _ = teacher
    one, _ = train(out, epochs=40, patience=40)
    two, _ = train(out, epochs=40, patience=40, members=2)
    assert two.w1.shape == (228, 2 * HIDDEN) and two.w2.shape == (2 * HIDDEN, len(two.outputs))
    # Member 0 is the single network (same fold, same seed), member 1 another.
    assert np.allclose(two.w1[:, :HIDDEN], one.w1)
    assert not np.allclose(two.w1[:, HIDDEN:], one.w1)
    x = (load(out)["features"] - two.mean) / two.std
    hidden = np.tanh(x @ two.w1 + two.b1)
    members = [hidden[:, i * HIDDEN:(i + 1) * HIDDEN] @ (2 * two.w2[i * HIDDEN:(i + 1) * HIDDEN])
               for i in range(2)]
    assert np.allclose(np.mean(members, axis=0) + two.b2, two.raw(load(out)["features"]))
    assert np.allclose(2 * two.w2[:HIDDEN], one.w2) and np.allclose(two.b1[:HIDDEN], one.b1)
    with pytest.raises(ValueError, match="members"):
        train(out, members=0)


def test_roc_auc():
    labels = np.array([0, 0, 1, 1])
    assert roc_auc(np.array([0.1, 0.2, 0.3, 0.4]), labels) == 1.0
    assert roc_auc(np.array([0.4, 0.3, 0.2, 0.1]), labels) == 0.0
    assert roc_auc(np.array([0.5, 0.5, 0.5, 0.5]), labels) == 0.5
    assert np.isnan(roc_auc(np.ones(3), np.ones(3)))


def test_validation_split():
    assert is_validation("random/010") and is_validation("random/990")
    assert not is_validation("random/011") and not is_validation("duck")
    # The confirmation objects are held out too, and none of them is in the catalogue.
    assert len(confirmation()) == 79 and all(is_validation(o) for o in confirmation())
    assert not set(confirmation()) & set(catalogue())


def test_a_bootstrap_over_objects_does_not_count_one_objects_scenes_as_independent():
    rng = np.random.default_rng(0)
    values = np.repeat([0.0, 1.0, 0.0, 1.0], 50)  # four objects, fifty scenes each
    objects = np.repeat(["a", "b", "c", "d"], 50)
    mean, low, high = mean_interval(values, rng)
    grouped_mean, grouped_low, grouped_high = mean_interval(values, rng, groups=objects)
    assert mean == grouped_mean == 0.5
    assert high - low < 0.2  # 200 scenes taken as independent: a narrow interval
    assert grouped_high - grouped_low > 0.7  # four objects: it could be almost anything
    # Twenty objects whose scenes each average one half: nothing varies between objects.
    mixed = np.tile([0.0, 1.0], 100)
    assert mean_interval(mixed, rng, groups=np.repeat(np.arange(20), 10)) == (0.5, 0.5, 0.5)


@pytest.fixture(scope="module")
def duck():
    return view_cloud("paper_duck", 20_000, camera_position=(0.35, -0.25, 0.35))


def test_the_planner_ranks_with_the_shipped_model():
    model = shipped()
    assert model is not None, "boxgrasp/data/quality.npz is missing"
    block = shapes.cloud("box")  # 12 x 7 x 6 cm
    # The ranking keys alone (twins_last, which moves the parallel jaw's 180° twins after the
    # distinct grasps, is tested in test_plan; pincher_first and taper_last below).
    options = {"viewpoint": [0.5, -0.4, 0.5], "up": [0, 0, 1], "max_results": 50,
               "hand": {"max_opening": 0.09}, "twins_last": False, "pincher_first": False,
               "taper_last": False, "flare_last": False}
    result = plan(block, **options)
    assert result.versions["model"] == model.version
    assert result.pregrasps
    scores = [g.scores for g in result.pregrasps]
    assert all(s.eps is not None and s.vol is not None and s.success is not None
               for s in scores)
    # The paper's threshold, force closure >= 0.5 — where the model knows boxes of that size —
    # then ranked by the predicted lift-and-shake success.
    known = [s.in_domain == 1 for s in scores]
    assert any(known)
    assert all(s.force_closure >= 0.5 for s, k in zip(scores, known, strict=True) if k)
    success = [s.success for s in scores]
    assert success == sorted(success, reverse=True)
    # The scores are the model's, for the answer's own features, context and pre-shape.
    kinds = np.array([g.preshape for g in result.pregrasps])
    again = model.predict(result._features, kinds, context=result._context, names=CONTEXT)
    assert np.allclose(again["success"], success)
    # Pick takes every hypothesis in both pre-shapes, each scored as its own pre-shape's (one
    # network pass, each row's outputs), and its first choice is the better of the two plans'.
    assert set(kinds) == {"backup", "pincher"}
    for kind in ("backup", "pincher"):
        alone = model.predict(result._features, kind, context=result._context, names=CONTEXT)
        assert np.array_equal(again["success"][kinds == kind], alone["success"][kinds == kind])
    firsts = [plan(block, preshape=kind, **options).pregrasps[0] for kind in ("backup", "pincher")]
    assert result.pregrasps[0].scores.success == pytest.approx(
        max(g.scores.success for g in firsts))
    # The paper's key ranks differently but keeps the same set.
    by_vol = plan(block, rank_by="vol", **options)
    assert [g.scores.vol for g in by_vol.pregrasps] == sorted(
        (g.scores.vol for g in by_vol.pregrasps), reverse=True)
    assert {g.hypothesis for g in by_vol.pregrasps} == {g.hypothesis for g in
                                                        result.pregrasps}
    # Hypotheses the model doubts are rejected with the probability that decided it.
    assert result.quality_rule == "threshold"
    strict = plan(block, filters={"quality": {"min_force_closure": 1.0, "fallback": False}},
                  **options)
    assert strict.pregrasps == [] and strict.quality_rule == "none"
    doubted = [r for r in strict.rejected if r.filter == "quality"]
    assert doubted and all(r.code == "low_force_closure" for r in doubted)
    assert "predicted force-closure probability" in doubted[0].reason
    assert "filters.quality.min_force_closure" in strict.explanation
    # With the fallback (the default), the task's first box answers anyway, below the
    # threshold, ranked as usual, and the plan says why; each pre-grasp carries the
    # probability it has.
    kept = plan(block, filters={"quality": {"min_force_closure": 1.0}}, **options)
    assert kept.pregrasps and "fallback" in kept.explanation
    assert kept.quality_rule == "fallback"
    assert all(g.scores.force_closure < 1.0 for g in kept.pregrasps)
    # ... the very hypotheses, in the same order, the plan gives with the filter off.
    off = plan(block, filters={"quality": {"enabled": False}}, **options)
    assert [g.hypothesis for g in kept.pregrasps] == [g.hypothesis for g in off.pregrasps]
    fallen = [g.scores.success for g in kept.pregrasps]
    assert fallen == sorted(fallen, reverse=True)
    # Where the threshold leaves something, the fallback changes nothing.
    same = plan(block, filters={"quality": {"fallback": True}}, **options)
    assert [g.hypothesis for g in same.pregrasps] == [g.hypothesis for g in result.pregrasps]
    assert same.explanation is None
    # Off, and ranked by the geometric score, the model only annotates.
    loose = plan(block, filters={"quality": {"enabled": False}}, rank_by="geometric", **options)
    geometric = [g.scores.geometric for g in loose.pregrasps]
    assert geometric == sorted(geometric, reverse=True)
    assert len(loose.pregrasps) >= len(result.pregrasps)


def test_a_backup_ranks_no_higher_than_its_pincher_twin(duck):
    """The teacher's pairs (the pincher held where the backup did not far more often than the
    reverse): a backup pre-grasp whose pincher twin survives ranks after it, by the lower of
    the two keys; one without a surviving twin keeps the model's place; the scores stay the
    model's."""
    boxes = [Box(np.zeros(3), np.eye(3), np.array([0.05, 0.04, 0.03]))]
    both = join([hypotheses_of(boxes, finger_length=0.05, preshape=kind) for kind in PRESHAPES])
    survivors = np.array([0, 1, 2, 24, 25, 26, 30])  # backups 0-2; their twins; a pincher
    key = np.array([0.9, 0.5, 0.7, 0.6, 0.8, 0.7, 0.65])
    best = pincher_first(both, survivors, key)
    # backup 0 (0.9) falls to its twin's 0.6, after it; backup 1 (0.5) stays below its twin;
    # backup 2 ties its twin and follows it.
    assert survivors[best].tolist() == [25, 26, 2, 30, 24, 0, 1]
    assert pincher_first(both, survivors[:3], key[:3]) is None  # no twin survives
    assert pincher_first(both, survivors[3:], key[3:]) is None  # no backup
    # A plan: the model ranked a backup of the duck's view above its pincher twin.
    options = {"viewpoint": [0.35, -0.25, 0.35], "up": [0, 0, 1], "max_results": 1000,
               "twins_last": False, "taper_last": False, "flare_last": False}
    model, ranked = plan(duck, pincher_first=False, **options), plan(duck, **options)
    place = {(g.box, g.face, g.orientation_deg, g.preshape): k
             for k, g in enumerate(ranked.pregrasps)}
    twin = {k: place.get((b, f, d, "pincher")) for (b, f, d, kind), k in place.items()
            if kind == "backup"}
    before = {(g.box, g.face, g.orientation_deg, g.preshape): k
              for k, g in enumerate(model.pregrasps)}
    assert any(before[(b, f, d, "backup")] < before.get((b, f, d, "pincher"), -1)
               for b, f, d, kind in before if kind == "backup")
    assert all(t is None or t < k for k, t in twin.items())
    assert sorted(g.hypothesis for g in ranked.pregrasps) == sorted(
        g.hypothesis for g in model.pregrasps)
    scores = {g.hypothesis: g.scores for g in model.pregrasps}
    assert all(scores[g.hypothesis] == g.scores for g in ranked.pregrasps)


def test_each_hand_type_is_ranked_by_its_own_model(tmp_path, monkeypatch):
    """A model shipped for a hand type ranks that type's plans; a type without one is ranked
    by the parallel jaw's."""
    from boxgrasp import quality
    from boxgrasp.teacher.hands import ThreeFingerHand

    with np.load(quality.SHIPPED) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["version"] = np.array("three-finger-test")
    arrays["w2"] = -arrays["w2"]  # other weights, other scores
    np.savez(tmp_path / "three.npz", **arrays)
    monkeypatch.setitem(quality.SHIPPED_BY_HAND, "three_finger", tmp_path / "three.npz")
    quality.shipped.cache_clear()
    try:
        jaw, three = shipped("parallel_jaw"), shipped("three_finger")
        assert three.version == "three-finger-test" and jaw.version != three.version
        assert shipped("five_finger").version == jaw.version
        block = shapes.cloud("box")  # 12 x 7 x 6 cm
        options = {"viewpoint": [0.5, -0.4, 0.5], "up": [0, 0, 1], "max_results": 50,
                   "filters": {"quality": {"enabled": False}}}
        result = plan(block, hand=ThreeFingerHand.PLANNER, **options)
        assert result.versions["model"] == three.version and result.pregrasps
        assert result.versions["model_taught_with"] == "three_finger"
        again = three.predict(result._features, np.array([g.preshape for g in result.pregrasps]),
                              context=result._context, names=CONTEXT)
        assert np.allclose(again["vol"], [g.scores.vol for g in result.pregrasps])
        other = plan(block, hand={"type": "five_finger"}, **options)
        assert other.versions["model"] == jaw.version
        assert other.versions["model_taught_with"] == "parallel_jaw"  # borrowed, and said
    finally:
        quality.shipped.cache_clear()


def test_the_model_does_not_judge_boxes_unlike_its_training_data(duck):
    """The paper's 14 cm duck with a 15 cm hand: the boxes are wider than any the model saw
    (the Panda opens 8 cm), so its scores are extrapolations, flagged, and not used to drop."""
    model = shipped()
    # A threshold no prediction reaches: only what the model may not judge survives it.
    result = plan(duck, viewpoint=[0.35, -0.25, 0.35], up=[0, 0, 1], task="show",
                  hand={"max_opening": 0.15}, max_results=50,
                  filters={"quality": {"min_force_closure": 1.0}})
    widest = model.domain[1][0] * 1.1
    wide = [g for g in result.pregrasps if g.width > widest]
    assert wide and all(g.scores.in_domain == 0 for g in wide)
    assert all(g.scores.force_closure < 1.0 for g in wide)  # kept all the same
    doubted = [r for r in result.rejected if r.filter == "quality"]
    assert doubted and all(r.code == "low_force_closure" for r in doubted)


def test_the_taper_is_the_slope_of_the_width_across_the_pads():
    """pad_taper: the width between the fingers fitted as a line across the pads, in the
    steepest band along the fingers; points beyond the opening or the pads do not count, and
    the hand's pose does not matter."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    hand = SimpleNamespace(finger_width=0.02, finger_length=0.05)
    x = rng.uniform(-0.0125, 0.0125, 4000)  # across the pads (the fingers 2 cm wide)
    z = rng.uniform(-0.05, 0.005, 4000)  # from just beyond the fingertips back to the palm
    side = rng.choice([-1.0, 1.0], 4000)

    def taper(half_width, pose=None, at=None, extra=None):
        pose = np.eye(3) if pose is None else pose
        at = np.zeros(3) if at is None else at
        local = np.column_stack([x, side * half_width, z])
        local = local if extra is None else np.concatenate([local, extra])
        h = SimpleNamespace(rotation=pose[None], position=at[None], opening=np.array([0.08]))
        return float(pad_taper(h, np.array([0]), local @ pose.T + at, hand)[0])

    assert taper(np.full(4000, 0.02)) == pytest.approx(0.0, abs=0.01)
    # Each side leaves the closing line by as much as it moves across: the width by twice.
    wedge = 0.02 + x
    assert taper(wedge) == pytest.approx(2.0, rel=0.05)
    assert taper(wedge) > TAPER_LIMIT > taper(0.02 + x / 4)
    turned = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    assert taper(wedge, turned, np.array([0.3, -0.2, 0.1])) == pytest.approx(taper(wedge), abs=1e-3)
    # The table or another wall 6 cm away, beyond the 8 cm opening; points off the pads.
    beyond = np.column_stack([rng.uniform(-0.02, 0.02, 500), rng.choice([-0.06, 0.06], 500),
                              rng.uniform(-0.05, 0, 500)])
    off = np.column_stack([rng.choice([-0.03, 0.03], 500), rng.uniform(-0.039, 0.039, 500),
                           rng.uniform(-0.05, 0, 500)])
    flat = np.full(4000, 0.02)
    assert taper(flat, extra=np.concatenate([beyond, off])) == pytest.approx(0.0, abs=0.01)
    # Nothing between the fingers: no slope to fit.
    assert taper(flat, at=np.array([1.0, 0, 0])) == 0.0
    # The 180° twin (across and closing turned over) has the same pads; both are answered.
    both = SimpleNamespace(rotation=np.stack([turned, turned * [-1, -1, 1]]),
                           position=np.zeros((2, 3)), opening=np.full(2, 0.08))
    local = np.column_stack([x, side * wedge, z])
    assert pad_taper(both, np.array([0, 1]), local @ turned.T, hand) == pytest.approx(
        [taper(wedge, turned)] * 2, abs=1e-6)


def test_a_grasp_on_a_narrowing_flank_ranks_after_those_on_flat_ones(duck):
    """taper_last: the survivors whose pads would close on a flank that narrows across them
    (scores.taper above the limit; a backup whose pincher twin does, too) come after the
    others, each group in the model's order; the same survivors with the same scores, and a
    backup still no higher than its pincher twin."""
    options = {"viewpoint": [0.35, -0.25, 0.35], "up": [0, 0, 1], "max_results": 1000,
               "twins_last": False, "flare_last": False}  # (flare_last: test_parts)
    model, ranked = plan(duck, taper_last=False, **options), plan(duck, **options)
    assert [g.hypothesis for g in ranked.pregrasps] != [g.hypothesis for g in model.pregrasps]
    assert sorted(g.hypothesis for g in ranked.pregrasps) == sorted(
        g.hypothesis for g in model.pregrasps)
    scores = {g.hypothesis: g.scores for g in model.pregrasps}
    assert all(scores[g.hypothesis] == g.scores for g in ranked.pregrasps)
    line = {g.hypothesis: (g.box, g.face, g.orientation_deg) for g in model.pregrasps}
    pincher = {line[g.hypothesis]: g for g in model.pregrasps if g.preshape == "pincher"}

    def steep(g):
        twin = pincher.get(line[g.hypothesis]) if g.preshape == "backup" else None
        return g.scores.taper > TAPER_LIMIT or (twin is not None and twin.scores.taper
                                                > TAPER_LIMIT)

    flags = [steep(g) for g in ranked.pregrasps]
    assert any(flags) and not all(flags)
    assert flags == sorted(flags)  # every flat one first
    assert ranked.pregrasps[0].scores.taper <= TAPER_LIMIT
    for group in (False, True):
        assert [g.hypothesis for g in ranked.pregrasps if steep(g) == group] == [
            g.hypothesis for g in model.pregrasps if steep(g) == group]
    place = {(g.box, g.face, g.orientation_deg, g.preshape): k
             for k, g in enumerate(ranked.pregrasps)}
    assert all(place.get((b, f, d, "pincher"), -1) < k
               for (b, f, d, kind), k in place.items() if kind == "backup")

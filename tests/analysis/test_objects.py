"""`track_objects`: every instance with stable ids (docs/DESIGN.md, "Every instance").

Held to the NumPy reference (`mhekf_jax.reference.track` with ``target=False``) for the
objects themselves; ids are checked against an independent numbering written here from the
reference's ages; the output files round-trip; the CLI writes both files.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.analysis.objects import (
    Objects,
    assign_ids,
    confirmed_lives,
    interpolate,
    link_ids,
    link_online,
    refine,
    relabel,
    tracklet_appearance,
)
from mhekf_jax.io.objects import load_objects, mot_rows, save_objects

IMAGE = (640, 480)
DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
if not DATA.exists():  # a checkout elsewhere than beside shared/
    DATA = Path("/work/shared/data")


def crossing(seed: int, num_frames: int = 24, num_objects: int = 4):
    """Objects crossing the image with missed detections and a few false positives."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([80, 80], [560, 400], (num_objects, 2))
    vel = rng.normal(0, 6, (num_objects, 2))
    size = rng.uniform([30, 60], [50, 110], (num_objects, 2))
    frames = []
    for t in range(num_frames):
        rows = []
        for k in range(num_objects):
            if rng.uniform() < 0.85:
                c = start[k] + vel[k] * t + rng.normal(0, 1.5, 2)
                rows.append(([*c, *size[k]], float(rng.uniform(0.6, 1.0))))
        if rng.uniform() < 0.3:
            rows.append(([*rng.uniform([0, 0], IMAGE), 40, 80], float(rng.uniform(0.5, 0.8))))
        frames.append(([r[0] for r in rows], [r[1] for r in rows]))
    return mk.Detections.from_frames(frames, image_size=IMAGE, max_detections=6)


def numbered(ages: np.ndarray) -> np.ndarray:
    """Ids from ages [T, K] (−1 empty, 0 born): a plain loop, births in (frame, column) order."""
    ids = np.full(ages.shape, -1)
    current = np.full(ages.shape[1], -1)
    nxt = 1
    for t in range(ages.shape[0]):
        for k in range(ages.shape[1]):
            if ages[t, k] == 0:
                current[k], nxt = nxt, nxt + 1
            elif ages[t, k] < 0:
                current[k] = -1
            ids[t, k] = current[k]
    return ids


@pytest.mark.parametrize("seed", [0, 3])
def test_objects_match_the_reference_without_a_target(x64, seed):
    dets = crossing(seed)
    p = mk.Params.default(IMAGE, jnp.float64, fps=10.0)
    got = mk.track_objects(dets, p, objects=5)
    want = reference.track(dets, p, capacity=1, context=5, target=False)
    np.testing.assert_allclose(np.asarray(got.box), want.context_box, rtol=1e-8, equal_nan=True)
    np.testing.assert_allclose(np.asarray(got.exist), want.context_exist, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(got.det), want.context_det)
    np.testing.assert_array_equal(np.asarray(got.id), numbered(want.context_age))
    assert not want.tracking.any()  # no target, ever
    assert (want.context_age == 0).sum() > 5  # births on many frames, frame 0 included
    assert (want.context_age[0] == 0).any()


def test_objects_that_wait_match_the_reference(x64):
    # DESIGN "Objects that wait": context_patience in seconds (fps 10), the shapes above
    dets = crossing(0)
    p = mk.Params.default(IMAGE, jnp.float64, fps=10.0).replace(context_patience=0.5)
    got = mk.track_objects(dets, p, objects=5)
    want = reference.track(dets, p, capacity=1, context=5, target=False)
    np.testing.assert_allclose(np.asarray(got.box), want.context_box, rtol=1e-8, equal_nan=True)
    np.testing.assert_allclose(np.asarray(got.exist), want.context_exist, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(got.id), numbered(want.context_age))
    plain = mk.track_objects(dets, p.replace(context_patience=np.inf), objects=5)
    # objects wait: more object-frames alive, and fewer ids for the same people
    assert (np.asarray(got.id) > 0).sum() > (np.asarray(plain.id) > 0).sum()
    assert np.asarray(got.id).max() <= np.asarray(plain.id).max()


def test_ids_are_stable_and_never_reused_on_a_real_sequence():
    dets = mk.load_detections(DATA / "mot15-tud" / "TUD-Campus" / "det" / "det.txt")
    objs = jax.tree.map(np.asarray, mk.track_objects(dets, objects=16))
    ids = objs.id
    live = ids > 0
    assert live.any(axis=1).all()
    for i in np.unique(ids[live]):
        t, k = np.nonzero(ids == i)
        assert len(np.unique(k)) == 1, f"id {i} moved between columns"
        assert np.array_equal(t, np.arange(t[0], t[-1] + 1)), f"id {i} has a gap"
    for t in range(ids.shape[0]):
        row = ids[t][live[t]]
        assert len(row) == len(np.unique(row))
    births = np.flatnonzero(np.diff(np.concatenate([[-1], ids[:, 0]])) != 0)
    assert len(births) > 1  # column 0 held several objects, each with its own id
    # confirmed and detected rows are what the MOT file holds
    rows = mot_rows(objs)
    assert len(rows) == int((objs.confirmed & objs.detected).sum())
    assert objs.confirmed[~live].sum() == 0 and objs.detected[~live].sum() == 0


def test_the_target_is_column_zero_and_keeps_id_one(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", seed=2, num_frames=40)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=dets.fps)
    objs = mk.track_objects(dets, p, objects=6, capacity=8, init_box=gt[0])
    single = mk.track(dets, p, capacity=8, init_box=gt[0], context=5)
    np.testing.assert_allclose(np.asarray(objs.box[:, 0]), np.asarray(single.map_box), rtol=1e-10)
    np.testing.assert_allclose(
        np.asarray(objs.box[:, 1:]), np.asarray(single.context_box), rtol=1e-10, equal_nan=True
    )
    assert bool(single.tracking.all())
    np.testing.assert_array_equal(np.asarray(objs.id[:, 0]), 1)
    np.testing.assert_array_equal(np.asarray(objs.exist[:, 0]), 1.0)
    assert int(objs.id[:, 1:].max()) > 1  # the others are numbered after it


def test_assign_ids_by_hand():
    # column 0: object from frame 0 to 1, deleted, a new one at frame 3; column 1: born at 1
    # and reborn at 2 on the same frame its old object was deleted (age 0 again)
    born = jnp.array([[1, 0], [0, 1], [0, 1], [1, 0]], bool)
    alive = jnp.array([[1, 0], [1, 1], [0, 1], [1, 1]], bool)
    np.testing.assert_array_equal(assign_ids(born, alive), [[1, -1], [1, 2], [-1, 3], [4, 3]])
    assert assign_ids(jnp.zeros((0, 3), bool), jnp.zeros((0, 3), bool)).shape == (0, 3)


def test_confirmed_lives_by_hand():
    ids = jnp.array([[1, 2], [1, 2], [3, 2], [3, -1]])
    reached = jnp.array([[0, 0], [0, 0], [0, 1], [0, 0]], bool)
    np.testing.assert_array_equal(confirmed_lives(ids, reached), [[0, 1], [0, 1], [0, 1], [0, 0]])


def test_vmap_over_settings_and_queries():
    dets = crossing(1)
    p = mk.Params.default(IMAGE, fps=10.0)
    deaths = [0.05, 1e-4]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[p.replace(context_death=d) for d in deaths])
    many = jax.vmap(lambda q: mk.track_objects(dets, q, objects=4))(batch)
    for i, d in enumerate(deaths):
        one = mk.track_objects(dets, p.replace(context_death=d), objects=4)
        np.testing.assert_array_equal(np.asarray(many.id[i]), np.asarray(one.id))
        np.testing.assert_allclose(
            np.asarray(many.box[i]), np.asarray(one.box), rtol=1e-5, equal_nan=True
        )
    stacked = mk.stack_detections([dets, crossing(2)], queries=["a", "b"])
    q = mk.track_objects(stacked, p, objects=4)
    assert q.id.shape == (2, dets.num_frames, 4)
    np.testing.assert_array_equal(
        np.asarray(q.id[1]), np.asarray(mk.track_objects(crossing(2), p, objects=4).id)
    )


def test_arguments_are_checked():
    dets = crossing(0, num_frames=4)
    with pytest.raises(ValueError, match="objects"):
        mk.track_objects(dets, objects=0)
    with pytest.raises(ValueError, match="objects must be >= 2"):
        mk.track_objects(dets, objects=1, init_box=[100, 100, 40, 80])
    with pytest.raises(TypeError, match="Detections"):
        mk.track_objects(np.zeros((4, 2, 4)))
    with pytest.raises(ValueError, match="context"):
        mk.make_config(4, context=0, target=False)


def test_files_round_trip(tmp_path):
    dets = crossing(0)
    objs = jax.tree.map(np.asarray, mk.track_objects(dets, objects=5))
    rows = mot_rows(objs)
    assert np.all(np.diff(rows[:, 0]) >= 0) and rows[:, 0].min() >= 1
    txt = save_objects(objs, tmp_path / "o.txt")
    back = load_objects(txt, num_frames=dets.num_frames)
    assert back.num_frames == dets.num_frames
    got = [(t + 1, i) for t, f in enumerate(back.frames) for i, _, _ in f]
    assert got == [(int(r[0]), int(r[1])) for r in rows]
    first = back.frames[int(rows[0, 0]) - 1][0][1]
    np.testing.assert_allclose(first[2:], rows[0, 4:6], atol=1e-3)
    js = save_objects(objs, tmp_path / "o.json", metadata={"query": "person"})
    doc = json.loads(js.read_text())
    assert doc["format"] == "mhekf-objects" and doc["metadata"]["query"] == "person"
    live = int((objs.id > 0).sum())
    assert sum(len(f["objects"]) for f in doc["frames"]) == live
    assert load_objects(js).ids == sorted(np.unique(objs.id[objs.confirmed]).tolist())


@pytest.mark.parametrize(
    "text, match",
    [
        ("1,1,2,3\n", "line 1: expected at least 6"),
        ("1,1,2,3,4,5\n2,x,2,3,4,5\n", "line 2: fields must be numbers"),
        ("0,1,2,3,4,5\n", "line 1: frame must be an integer >= 1"),
        ("1,-1,2,3,4,5\n", "line 1: id must be an integer >= 1"),
        ("1,1,2,3,-4,5\n", "line 1: width and height"),
    ],
)
def test_bad_mot_files_name_the_line(tmp_path, text, match):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_objects(f)


def test_bad_json_names_the_frame(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text('{"format": "mhekf-objects", "frames": [{"objects": []}, {"objects": [{}]}]}')
    with pytest.raises(ValueError, match="frame 1"):
        load_objects(f)


def test_an_empty_mot_file_has_no_objects(tmp_path):
    f = tmp_path / "empty.txt"
    f.write_text("")
    assert load_objects(f).num_frames == 0
    assert load_objects(f, num_frames=3).frames == [[], [], []]


# ---------------------------------------------------------------------------------------------
# the offline step: link_ids, interpolate, refine


def walk(ident, frames, x0, vx, h=40.0, y=100.0):
    """MOT rows of one id walking at vx px/frame (fps 10), boxes h/2 x h."""
    return [[t, ident, x0 + vx * (t - frames[0]), y, h / 2, h, 0.9, -1, -1, -1] for t in frames]


def test_link_ids_joins_a_gap_along_the_velocity():
    # id 1 walks right at 4 px/frame over frames 1-10, vanishes, id 5 appears where 1 would
    # be at frame 16 (x = 4 * 15 = 60) and goes on; id 9 appears elsewhere at frame 16
    rows = np.array(
        walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 60, 4) + walk(9, range(16, 26), 300, 4)
    )
    assert link_ids(rows, fps=10.0) == {1: 1, 5: 1, 9: 9}
    # the gap is 6 frames = 0.6 s: too long for max_gap 0.5 s
    assert link_ids(rows, fps=10.0, max_gap=0.5) == {1: 1, 5: 5, 9: 9}
    # 20 px off the extrapolation (half a height): the cost is 0.5, not below max_dist 0.5
    off = rows.copy()
    off[off[:, 1] == 5, 2] += 20
    assert link_ids(off, fps=10.0)[5] == 5
    assert link_ids(off, fps=10.0, max_dist=0.6)[5] == 1
    # a different height (x 1.5) is another object
    tall = rows.copy()
    tall[tall[:, 1] == 5, 5] *= 1.5
    assert link_ids(tall, fps=10.0)[5] == 5


def test_link_ids_is_greedy_and_one_to_one():
    # 1 ends; 2 (exactly on 1's path) and 3 (4 px off) both start 3 frames later; 2 wins,
    # 3 stays itself; 2 ends and 4 continues it: the chain 1 -> 2 -> 4 takes id 1
    rows = np.array(
        walk(1, range(1, 6), 0, 4)
        + walk(2, range(8, 12), 28, 4)
        + walk(3, range(8, 12), 32, 4)
        + walk(4, range(14, 18), 52, 4)
    )
    assert link_ids(rows, fps=10.0) == {1: 1, 2: 1, 3: 3, 4: 1}
    assert link_ids(np.zeros((0, 10)), fps=10.0) == {}


def lives(*objs, num_frames=30):
    """`Objects` [T, K] from (id, column, live frames, shown frames, x0, vx[, h]) of walkers:
    an object holds its column on its live frames (0-based) and is reported (confirmed,
    detected) on its shown ones; boxes (cx, cy, w, h) = (x0 + vx * (t - first live), 100,
    h / 2, h); h 40 unless given."""
    k = 1 + max(o[1] for o in objs)
    box = np.full((num_frames, k, 4), np.nan)
    ids = np.full((num_frames, k), -1)
    shown = np.zeros((num_frames, k), bool)
    for ident, col, live, seen, x0, vx, *h in objs:
        h = h[0] if h else 40.0
        for t in live:
            box[t, col] = [x0 + vx * (t - live[0]), 100.0, h / 2, h]
            ids[t, col] = ident
        shown[list(seen), col] = True
    on = ids > 0
    return Objects(box, ids, on * 0.9, on, shown, np.where(shown, 0, -1))


def test_link_online_joins_a_dead_object_along_its_velocity():
    # 1 walks right at 4 px/frame, reported on frames 0-9, coasts on 10-11 and dies; 5 is
    # born at frame 15 where 1 would be (4 * 15 = 60), 9 at frame 15 elsewhere
    o = lives(
        (1, 0, range(0, 12), range(0, 10), 0, 4),
        (5, 1, range(15, 25), range(15, 25), 60, 4),
        (9, 2, range(15, 25), range(15, 25), 300, 4),
    )
    assert link_online(o, fps=10.0) == {1: 1, 5: 1, 9: 9}
    # the gap from 1's last report (frame 9) to frame 15 is 6 frames: 0.6 s > 0.5 s
    assert link_online(o, fps=10.0, max_gap=0.5)[5] == 5
    assert link_online(o, fps=10.0, max_gap=0.6)[5] == 1
    # 21 px off the extrapolation: cost 21 / 40 = 0.525 is not below max_dist 0.5
    off = lives(
        (1, 0, range(0, 12), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 81, 4)
    )
    assert link_online(off, fps=10.0)[5] == 5
    assert link_online(off, fps=10.0, max_dist=0.6)[5] == 1
    # a height x 1.5 is another object
    tall = lives(
        (1, 0, range(0, 10), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 60, 4, 60.0)
    )
    assert link_online(tall, fps=10.0)[5] == 5
    # without the velocity (moving back to where 1 was last seen) it is far from the path
    back = lives(
        (1, 0, range(0, 10), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 36, 0)
    )
    assert link_online(back, fps=10.0)[5] == 5


def test_link_online_never_takes_a_live_object_and_is_one_to_one():
    # 1 is still alive (coasting, unreported) on 5's first live frame: no link, although 5
    # is on 1's path; the same with 1 dead one frame earlier links
    alive = lives(
        (1, 0, range(0, 16), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 60, 4)
    )
    assert link_online(alive, fps=10.0)[5] == 5
    dead = lives(
        (1, 0, range(0, 15), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 60, 4)
    )
    assert link_online(dead, fps=10.0)[5] == 1
    # 2 (on 1's path) and 3 (4 px off) are both first reported on frame 7: 2 takes 1's id,
    # 3 keeps its own; 2 dies and 4 continues it: the chain takes id 1
    o = lives(
        (1, 0, range(0, 5), range(0, 5), 0, 4),
        (2, 1, range(7, 11), range(7, 11), 28, 4),
        (3, 2, range(7, 11), range(7, 11), 32, 4),
        (4, 0, range(13, 17), range(13, 17), 52, 4),
    )
    assert link_online(o, fps=10.0) == {1: 1, 2: 1, 3: 3, 4: 1}
    # a birth one frame after another's that fits better cannot take the id back
    late = lives(
        (1, 0, range(0, 5), range(0, 5), 0, 4),
        (3, 1, range(7, 11), range(7, 11), 36, 4),  # 8 px off at frame 7: cost 0.2
        (2, 2, range(8, 12), range(8, 12), 32, 4),  # exactly on the path at frame 8
    )
    assert link_online(late, fps=10.0) == {1: 1, 2: 2, 3: 1}
    empty = lives((1, 0, range(0, 5), [], 0, 4))
    assert link_online(empty, fps=10.0) == {}
    with pytest.raises(ValueError, match=r"shape \[T, K\]"):
        link_online(o._replace(id=o.id[None]), fps=10.0)


def test_link_online_takes_the_cheapest_first_or_the_most_recently_lost():
    # 1 was last reported on frame 3 and its extrapolation passes 4 px from 5's first centre
    # (cost 0.1); 2 was last reported on frame 11 and passes 16 px off (cost 0.4): the
    # cheapest-first order (the default) gives 5 to 1, the matching cascade to 2
    o = lives(
        (1, 0, range(0, 6), range(0, 4), 0, 4),
        (2, 1, range(0, 14), range(0, 12), 20, 4),
        (5, 2, range(15, 25), range(15, 25), 64, 4),
    )
    assert link_online(o, fps=10.0) == {1: 1, 2: 2, 5: 1}
    assert link_online(o, fps=10.0, order="recent") == {1: 1, 2: 2, 5: 2}
    with pytest.raises(ValueError, match="order must be one of"):
        link_online(o, fps=10.0, order="nearest")


def test_link_online_decides_each_birth_from_the_frames_up_to_it():
    # on a tracked sequence: cutting the sequence just after a birth's first report never
    # changes that birth's id (nothing after it enters the decision)
    dets = crossing(2, num_frames=60)
    objs = jax.tree.map(np.asarray, mk.track_objects(dets, objects=6))
    full = link_online(objs, fps=10.0, max_gap=3.0, max_dist=2.0)
    assert len(set(full.values())) < len(full), "the case must link something"
    shown = (objs.id > 0) & objs.confirmed & objs.detected
    for ident, head in full.items():
        first = int(np.nonzero((objs.id == ident) & shown)[0].min())
        cut = jax.tree.map(lambda a, n=first + 1: a[:n], objs)
        assert link_online(cut, fps=10.0, max_gap=3.0, max_dist=2.0)[ident] == head


def coloured(o: Objects, colours: dict[int, np.ndarray]) -> tuple[Objects, mk.Detections]:
    """``o`` taking, where shown, the detection in its own column's slot, and detections whose
    embedding there is the object's colour (``colours``: id -> vector; zero elsewhere)."""
    t_n, k = o.id.shape
    det = np.where(o.detected, np.arange(k)[None, :], -1)
    emb = np.zeros((t_n, k, 3))
    for ident, c in colours.items():
        emb[o.id == ident] = c
    d = mk.Detections(np.ones((t_n, k, 4)), np.ones((t_n, k)), np.ones((t_n, k), bool),
                      (640, 480)).with_embeddings(emb)  # fmt: skip
    return o._replace(det=det), d


def test_link_online_colour_rule_finds_lookalikes_and_vetoes_strangers():
    red, blue = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    # 21 px off the extrapolation: motion cost 0.525, too far for motion alone (0.5), not
    # for one who looks the same (appearance_max_dist 1)
    off = lives(
        (1, 0, range(0, 12), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 81, 4)
    )
    o, d = coloured(off, {1: red, 5: 3.0 * red})
    assert link_online(o, fps=10.0)[5] == 5  # no embeddings given: motion only
    assert link_online(o, fps=10.0, dets=d)[5] == 1
    assert link_online(o, fps=10.0, dets=d, appearance_max_dist=0.5)[5] == 5
    # exactly on the path, but another colour: not taken; cosine 0.6 passes min_cos 0.5 only
    on_path = lives(
        (1, 0, range(0, 12), range(0, 10), 0, 4), (5, 1, range(15, 25), range(15, 25), 60, 4)
    )
    o, d = coloured(on_path, {1: red, 5: blue})
    assert link_online(o, fps=10.0)[5] == 1
    assert link_online(o, fps=10.0, dets=d)[5] == 5
    o, d = coloured(on_path, {1: red, 5: 0.6 * red + 0.8 * blue})
    assert link_online(o, fps=10.0, dets=d)[5] == 5
    assert link_online(o, fps=10.0, dets=d, min_cos=0.5)[5] == 1
    # causal: B is judged by the detection it was born on, not by what it takes later
    o, d = coloured(on_path, {1: red, 5: blue})
    emb = np.array(d.embeddings)
    emb[15, 1] = red
    assert link_online(o, fps=10.0, dets=d.with_embeddings(emb))[5] == 1
    emb = np.array(d.embeddings)
    emb[16:, 1] = red
    assert link_online(o, fps=10.0, dets=d.with_embeddings(emb))[5] == 5
    # an object without a colour (zero vectors) is judged by motion; detections without
    # embeddings too; detections of another sequence are refused
    o, d = coloured(on_path, {1: red})
    assert link_online(o, fps=10.0, dets=d)[5] == 1
    plain = mk.Detections(d.boxes, d.scores, d.valid, d.image_size)
    assert link_online(o, fps=10.0, dets=plain)[5] == 1
    short = mk.Detections(d.boxes[:20], d.scores[:20], d.valid[:20], d.image_size)
    short = short.with_embeddings(np.asarray(d.embeddings)[:20])
    with pytest.raises(ValueError, match="do not come from these detections"):
        link_online(o, fps=10.0, dets=short)


def test_link_ids_colour_rule_links_lookalikes_and_vetoes_strangers():
    # the pair of the test above, with B 20 px off the extrapolation: motion cost 0.5
    rows = np.array(walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 80, 4))
    red, blue = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    assert link_ids(rows, fps=10.0) == {1: 1, 5: 5}  # motion only: 0.5 is not below 0.5
    same = {1: red, 5: 2.0 * red}  # vectors need not be unit: cos = 1
    assert link_ids(rows, fps=10.0, appearance=same) == {1: 1, 5: 1}  # 0.5 < 1.0
    assert link_ids(rows, fps=10.0, appearance=same, appearance_max_dist=0.5)[5] == 5
    assert link_ids(rows, fps=10.0, appearance={1: red, 5: blue})[5] == 5  # cos 0 < 0.7
    # cos exactly at the threshold links, just below does not
    tilt = np.array([0.7, np.sqrt(1 - 0.49), 0.0])
    assert link_ids(rows, fps=10.0, appearance={1: red, 5: tilt}, min_cos=0.7)[5] == 1
    assert link_ids(rows, fps=10.0, appearance={1: red, 5: tilt}, min_cos=0.71)[5] == 5
    # B 45 px off (cost 1.125): beyond the colour rule's bound too, unless it is raised
    far = np.array(walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 105, 4))
    assert link_ids(far, fps=10.0, appearance=same)[5] == 5
    assert link_ids(far, fps=10.0, appearance=same, appearance_max_dist=1.2)[5] == 1
    # a perfect motion fit between strangers is vetoed
    exact = np.array(walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 60, 4))
    assert link_ids(exact, fps=10.0, appearance={1: red, 5: blue})[5] == 5
    # a tracklet without a vector (absent, or zero) is judged by motion alone
    assert link_ids(exact, fps=10.0, appearance={1: red})[5] == 1
    assert link_ids(exact, fps=10.0, appearance={1: red, 5: np.zeros(3)})[5] == 1
    assert link_ids(rows, fps=10.0, appearance={1: red})[5] == 5
    # refine passes the rule on: linked, and the gap filled under id 1
    out, mapping = refine(rows, fps=10.0, appearance=same)
    assert mapping == {1: 1, 5: 1}
    np.testing.assert_array_equal(np.unique(out[:, 1]), [1])
    np.testing.assert_array_equal(out[:, 0], np.arange(1, 26))
    with pytest.raises(ValueError, match=r"appearance\[5\] must be 3 finite numbers"):
        link_ids(rows, fps=10.0, appearance={1: red, 5: np.ones(2)})


def _objects(ids, det, detected):
    ids = np.asarray(ids)
    t, k = ids.shape
    return mk.Objects(
        np.zeros((t, k, 4)), ids, np.ones((t, k)), np.ones((t, k), bool),
        np.asarray(detected, bool), np.asarray(det),
    )  # fmt: skip


def test_tracklet_appearance_is_the_unit_mean_of_the_taken_detections():
    # frame 0: id 3 takes slot 0 (2, 0, 0), id 4 coasts; frame 1: id 3 takes slot 1
    # (0, 0, 5), id 4 takes slot 0 (0, 3, 4); frame 2: id 3 takes a zero embedding
    emb = np.zeros((3, 2, 3))
    emb[0, 0] = [2, 0, 0]
    emb[1, 1] = [0, 0, 5]
    emb[1, 0] = [0, 3, 4]
    plain = mk.Detections(np.ones((3, 2, 4)), np.ones((3, 2)), np.ones((3, 2), bool), IMAGE)
    dets = plain.with_embeddings(emb)
    objs = _objects(
        ids=[[3, 4], [3, 4], [3, -1]], det=[[0, -1], [1, 0], [1, -1]],
        detected=[[True, False], [True, True], [True, False]],
    )  # fmt: skip
    app = tracklet_appearance(objs, dets)
    assert sorted(app) == [3, 4]
    np.testing.assert_allclose(app[3], [0.5**0.5, 0.0, 0.5**0.5])  # (1, 0, 0) + (0, 0, 1)
    np.testing.assert_allclose(app[4], [0.0, 0.6, 0.8])
    # an object that never took a detection with a nonzero embedding has none
    none = _objects(ids=[[7, -1]] * 3, det=[[-1, -1]] * 3, detected=[[False, False]] * 3)
    assert tracklet_appearance(none, dets) == {}
    with pytest.raises(ValueError, match="needs detections with embeddings"):
        tracklet_appearance(objs, plain)
    with pytest.raises(ValueError, match="do not come from these detections"):
        tracklet_appearance(_objects([[3, 4]], [[0, 1]], [[True, True]]), dets)


def test_interpolate_fills_gaps_up_to_max_frames():
    rows = np.array(walk(1, [1, 2, 6], 0, 4) + walk(2, [1, 9], 0, 1))
    out = interpolate(rows, 4)
    one = out[out[:, 1] == 1]
    np.testing.assert_array_equal(one[:, 0], [1, 2, 3, 4, 5, 6])
    np.testing.assert_allclose(one[:, 2], [0, 4, 8, 12, 16, 20])
    assert (out[:, 1] == 2).sum() == 2  # its gap of 8 frames is longer than 4
    assert np.all(np.diff(out[:, 0]) >= 0)


def test_interpolate_uses_the_coasting_boxes_inside_gaps():
    # id 1 reported on frames 1, 2 and 8; the filter coasted it on 3-5 (boxes off the line)
    # and deleted it on 6-7; id 2 coasted on frame 3 outside any gap of its own; rows of id 1
    # coasting on frame 12 (after its last row) and reported frames in `coasting` are ignored
    rows = np.array(walk(1, [1, 2, 8], 0, 4) + walk(2, [1, 2], 300, 4))
    coast = np.array(
        walk(1, [1, 2], 0, 4) + walk(1, [3, 4, 5], 100, 1) + walk(1, [12], 0, 0)
        + walk(2, [3], 300, 4)
    )  # fmt: skip
    coast[:, 6] = 0.3
    out = interpolate(rows, 10, coasting=coast)
    one = out[out[:, 1] == 1]
    np.testing.assert_array_equal(one[:, 0], np.arange(1, 9))
    np.testing.assert_allclose(one[2:5, 2], [100, 101, 102])  # the filter's boxes
    np.testing.assert_allclose(one[2:5, 6], 0.3)  # and their existence
    # 6, 7: linear between the last coasting box (frame 5, x 102) and frame 8 (x 28)
    np.testing.assert_allclose(one[5:7, 2], [102 + (28 - 102) / 3, 102 + 2 * (28 - 102) / 3])
    np.testing.assert_allclose(one[[0, 1, 7], 2], [0, 4, 28])  # the reported rows as they were
    assert (out[:, 1] == 2).sum() == 2  # no gap of id 2: its coasting row is not used
    # without coasting rows (None or none in the gap): the linear fill of before
    np.testing.assert_array_equal(interpolate(rows, 10, coasting=None), interpolate(rows, 10))
    np.testing.assert_array_equal(
        interpolate(rows, 10, coasting=np.zeros((0, 10))), interpolate(rows, 10)
    )
    # a gap longer than max_frames stays a gap, coasting boxes or not
    assert (interpolate(rows, 5, coasting=coast)[:, 1] == 1).sum() == 3


def test_refine_relabels_the_coasting_rows_with_the_links():
    # 1 ends on frame 10 and coasts on 11-12; 5 continues it from frame 16: the gap 11-15 of
    # the linked id 1 takes 1's coasting boxes, then the line to 5's first box
    rows = np.array(walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 60, 4))
    coast = np.array(walk(1, [11, 12], 50, 4))
    out, mapping = refine(rows, fps=10.0, coasting=coast)
    assert mapping == {1: 1, 5: 1}
    np.testing.assert_array_equal(out[:, 0], np.arange(1, 26))
    np.testing.assert_allclose(out[10:12, 2], [50, 54])
    np.testing.assert_allclose(out[12:15, 2], 54 + (60 - 54) * np.arange(1, 4) / 4)
    plain, _ = refine(rows, fps=10.0)
    np.testing.assert_array_equal(refine(rows, fps=10.0, coasting=None)[0], plain)


def test_refine_links_then_fills_and_relabels_objects():
    rows = np.array(walk(1, range(1, 11), 0, 4) + walk(5, range(16, 26), 60, 4))
    out, mapping = refine(rows, fps=10.0)
    assert mapping == {1: 1, 5: 1}
    np.testing.assert_array_equal(out[:, 0], np.arange(1, 26))
    np.testing.assert_allclose(out[:, 2], 4 * np.arange(25))  # the gap on the straight line
    objs = mk.Objects(
        np.zeros((2, 2, 4)), np.array([[1, 5], [5, -1]]), np.ones((2, 2)),
        np.ones((2, 2), bool), np.ones((2, 2), bool), np.zeros((2, 2), int),
    )  # fmt: skip
    np.testing.assert_array_equal(relabel(objs, mapping).id, [[1, 1], [1, -1]])


# ---------------------------------------------------------------------------------------------
# the sequence-level choice for every instance (issue 22's evidence, issue 23's objects)


def test_adaptive_objects_keep_the_setting_of_largest_frame_evidence():
    from mhekf_jax.analysis.adapt import scale_noise
    from mhekf_jax.analysis.objects import _OUTPUTS, _objects_config
    from mhekf_jax.core.filter import _NO_BOX, _track_arrays

    dets = crossing(3)
    p = mk.Params.default(IMAGE, fps=10.0)
    res = mk.track_objects_adaptive(
        dets, p, objects=4, accel=(0.25, 4.0), meas=(1.0, 2.0), size=(1.0, 8.0)
    )
    assert res.settings == [
        {"accel": a, "meas": m, "size": z} for a in (0.25, 4.0) for m in (1.0, 2.0)
        for z in (1.0, 8.0)
    ]  # fmt: skip
    padded = dets.padded()
    config = _objects_config(4, 16, False, "pda", None, "auto")
    ev, ids = [], []
    for s in res.settings:  # each setting by a plain, unbatched call
        q = scale_noise(p, s["accel"], s["meas"], s["size"])
        out = _track_arrays(
            padded.boxes, padded.scores, padded.valid, q, _NO_BOX, config=config,
            has_init=False, outputs=_OUTPUTS + ("frame_log_evidence",), embeddings=None,
            init_template=None,
        )  # fmt: skip
        ev.append(float(jnp.sum(out.frame_log_evidence)))
        ids.append(np.asarray(mk.track_objects(dets, q, objects=4).id))
    np.testing.assert_allclose(res.log_evidence, ev, rtol=1e-5, atol=1e-3)
    assert len(set(np.round(ev, 1))) > 1  # the settings differ, so the choice means something
    assert res.index == int(np.argmax(ev))
    assert res.setting == res.settings[res.index]
    np.testing.assert_allclose(res.weights.sum(), 1.0)
    one = mk.track_objects(dets, res.params, objects=4)
    np.testing.assert_array_equal(np.asarray(res.objects.id), ids[res.index])
    np.testing.assert_array_equal(np.asarray(res.objects.id), np.asarray(one.id))
    np.testing.assert_array_equal(np.asarray(res.objects.confirmed), np.asarray(one.confirmed))
    np.testing.assert_allclose(
        np.asarray(res.objects.box), np.asarray(one.box), rtol=1e-5, equal_nan=True
    )
    want = float(p.accel_rel_pos) * res.setting["accel"]
    np.testing.assert_allclose(float(res.params.accel_rel_pos), want, rtol=1e-6)


def test_adaptive_objects_with_a_target_and_its_arguments_checked():
    from mhekf_jax.analysis.adapt import scale_noise
    from mhekf_jax.analysis.objects import _OUTPUTS, _objects_config
    from mhekf_jax.core.filter import _track_arrays

    dets = crossing(1, num_frames=16)
    p = mk.Params.default(IMAGE, fps=10.0)
    box = [float(v) for v in np.asarray(dets.boxes[0, 0])]
    res = mk.track_objects_adaptive(dets, p, objects=4, init_box=box, capacity=4,
                                    accel=(0.25, 4.0), meas=(1.0, 2.0), size=(1.0,))  # fmt: skip
    padded = dets.padded()
    config = _objects_config(4, 4, True, "pda", None, "auto")
    ev, boxes = [], []
    for s in res.settings:  # each setting by a plain call, the target included
        q = scale_noise(p, s["accel"], s["meas"], s["size"])
        out = _track_arrays(
            padded.boxes, padded.scores, padded.valid, q, jnp.asarray(box), config=config,
            has_init=True, outputs=_OUTPUTS + ("frame_log_evidence",), embeddings=None,
            init_template=None,
        )  # fmt: skip
        ev.append(float(jnp.sum(out.frame_log_evidence)))
        boxes.append(np.asarray(mk.track_objects(dets, q, objects=4, init_box=box, capacity=4).box))
    np.testing.assert_allclose(res.log_evidence, ev, rtol=1e-5, atol=1e-3)
    assert res.index == int(np.argmax(ev))
    # the settings' tracks differ, so a wrong pick would show in the boxes
    assert any(not np.allclose(b, boxes[res.index], equal_nan=True) for b in boxes)
    np.testing.assert_allclose(np.asarray(res.objects.box), boxes[res.index], rtol=1e-5,
                               atol=1e-3, equal_nan=True)  # fmt: skip
    one = mk.track_objects(dets, res.params, objects=4, init_box=box, capacity=4)
    np.testing.assert_array_equal(np.asarray(res.objects.id), np.asarray(one.id))
    assert int(res.objects.id[0, 0]) == 1
    with pytest.raises(ValueError, match="objects must be >= 2"):
        mk.track_objects_adaptive(dets, objects=1, init_box=box)
    with pytest.raises(ValueError, match="accel must be a non-empty list"):
        mk.track_objects_adaptive(dets, objects=4, accel=())
    with pytest.raises(ValueError, match="unbatched"):
        mk.track_objects_adaptive(dets, p.stack(2), objects=4)
    with pytest.raises(TypeError, match="Detections"):
        mk.track_objects_adaptive(np.zeros((4, 2, 4)))
    stacked = mk.stack_detections([dets, dets], queries=["a", "b"])
    with pytest.raises(TypeError, match="one query"):
        mk.track_objects_adaptive(stacked)

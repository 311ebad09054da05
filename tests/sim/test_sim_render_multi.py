"""Drawing every scenario (avoid_v0's circles, dogfight_v0's dead fighters and missiles) and a
VecEnv with no agents."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from fedmarl.sim import render
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import sim

SCENARIOS = {
    "encircle_v0": dict(max_steps=12),
    "avoid_v0": dict(n_uavs=6, max_steps=12),
    "dogfight_v0": dict(max_steps=12),
}


def _episode(name: str, steps: int = 12, seed: int = 0, **kw):
    """Play `name` with random actions; returns (env, [snapshot per tick])."""
    env = sim.make(name, render_mode="rgb_array", **{**SCENARIOS[name], **kw})
    env.reset(seed=seed)
    snaps = [env.snapshot()]
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: env.action_space(a).sample() for a in env.agents})
        snaps.append(env.snapshot())
    return env, snaps


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])  # (width, height)


def _gids(ax, prefix: str) -> set[str]:
    return {a.get_gid()[len(prefix) :] for a in ax.get_children() if (a.get_gid() or "").startswith(prefix)}


def _axes(snaps, **kw):
    fig = render._figure((300, 300))
    ax = fig.add_subplot(1, 1, 1)
    render.draw(ax, snaps, **kw)
    return ax


def _trail(ax, name: str) -> list[np.ndarray]:
    return [np.column_stack(ln.get_data()) for ln in ax.lines if ln.get_gid() == f"trail:{name}"]


# -- images of every scenario ----------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_rgb_array_render_of_each_scenario(name):
    env, _ = _episode(name)
    img = env.render()
    assert img.shape == (480, 480, 3) and img.dtype == np.uint8
    assert img.std() > 0


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_episode_png_of_each_scenario_has_the_asked_size(name, tmp_path):
    from matplotlib.image import imread

    _, snaps = _episode(name)
    path = render.save_episode_png(snaps, tmp_path / name / "ep.png", size_px=(640, 400))
    assert _png_size(path) == (640, 400)
    assert imread(path).shape[:2] == (400, 640)


# -- what is drawn ---------------------------------------------------------------------------


def test_free_missile_slots_and_dead_fighters_leave_no_pixel():
    core = sim.make_core("dogfight_v0", n_blue=2, n_red=2)
    snap = core.snapshot(core.reset(0, [0], [0]), 0)
    F = 4
    assert not snap["alive"][F:].any()  # every slot free at spawn
    base = render.render_frame(snap)

    moved = {**snap, "pos": snap["pos"].copy()}
    moved["pos"][F:] = [15.0, -15.0]  # free slots to an empty corner: still nothing there
    np.testing.assert_array_equal(render.render_frame(moved), base)
    flying = {**moved, "alive": snap["alive"].copy()}
    flying["alive"][F] = True  # the same slot in flight is drawn (the check above can fail)
    assert (render.render_frame(flying) != base).any()

    dead = {**snap, "alive": snap["alive"].copy(), "pos": snap["pos"].copy()}
    dead["alive"][0] = False
    img_dead = render.render_frame(dead)
    assert (img_dead != base).any()
    dead["pos"][0] = [-15.0, 15.0]  # where a dead fighter sits does not matter
    np.testing.assert_array_equal(render.render_frame(dead), img_dead)


def test_only_active_and_alive_rows_get_a_body():
    core = sim.make_core("dogfight_v0", n_blue=2, n_red=2)
    snap = core.snapshot(core.reset(0, [0], [0]), 0)
    snap["alive"] = snap["alive"].copy()
    snap["active"] = snap["active"].copy()
    snap["alive"][[0, 6]] = [False, True]  # blue_0 shot down; entity 6, blue_1's first slot, in flight
    snap["active"][3] = False  # red_1's process died
    names = snap["name"].tolist()
    assert _gids(_axes(snap), "body:") == {"blue_1", "red_0", names[6]}


def test_a_dead_fighters_trail_ends_where_it_died():
    # Play until a fighter is shot down (blue fires at every chance, red is scripted).
    env = sim.make("dogfight_v0", render_mode="rgb_array", n_blue=3, n_red=3)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    snaps = [env.snapshot()]
    while env.agents and snaps[-1]["alive"][:6].all():
        env.step({a: np.array([0.3, rng.uniform(-0.3, 0.3), 1.0], np.float32) for a in env.agents})
        snaps.append(env.snapshot())
    for _ in range(5):  # a few ticks past the death
        if not env.agents:
            break
        env.step({a: np.zeros(3, np.float32) for a in env.agents})
        snaps.append(env.snapshot())
    dead = [e for e in range(6) if not snaps[-1]["alive"][e]]
    assert dead, "no fighter died: pick another seed"
    ax = _axes(snaps, missile_tail=None)
    for e in dead:
        name = snaps[-1]["name"][e]
        k = next(t for t, s in enumerate(snaps) if not s["alive"][e])  # first tick seen dead
        (line,) = _trail(ax, name)
        np.testing.assert_array_equal(line, np.stack([s["pos"][e] for s in snaps[: k + 1]]))
        assert name not in _gids(ax, "body:")
    # The live frame keeps the dead fighter's track but not its body.
    assert {snaps[-1]["name"][e] for e in dead}.isdisjoint(_gids(_axes(snaps), "body:"))


def _one_entity_episode(mask, kind="missile"):
    """Snapshots of one entity moving 1 m a tick along x, alive where `mask`."""
    return [
        {
            "name": np.array(["m"]),
            "team": np.array(["blue"]),
            "pos": np.array([[float(t), 0.0]]),
            "heading": np.zeros(1),
            "alive": np.array([bool(a)]),
            "active": np.ones(1, bool),
            "entity_kind": np.array([kind]),
            "t": np.array(t),
        }
        for t, a in enumerate(mask)
    ]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=30), st.sampled_from(["missile", "fighter"]))
def test_trails_cover_the_ticks_alive_plus_the_stop(mask, kind):
    """Each trail is one run of alive ticks and the point where it stopped (x = tick here)."""
    m = np.array(mask)
    T = len(m)
    want = []
    t = 0
    while t < T:
        if m[t]:
            a = t
            while t < T and m[t]:
                t += 1
            want.append(list(range(a, min(t + 1, T))))
        t += 1
    got = [
        line[:, 0].astype(int).tolist()
        for line in _trail(_axes(_one_entity_episode(mask, kind), missile_tail=None), "m")
    ]
    assert got == want
    # The live frame: a missile shows only its flight under way, at most MISSILE_TAIL ticks of it.
    live = [line[:, 0].astype(int).tolist() for line in _trail(_axes(_one_entity_episode(mask, kind)), "m")]
    if kind == "fighter":
        assert live == want
    elif m[-1]:
        assert live == [want[-1][-render.MISSILE_TAIL :]]
    else:
        assert live == []
    assert ("m" in _gids(_axes(_one_entity_episode(mask, kind)), "body:")) == bool(m[-1])


def test_obstacles_are_filled_and_goals_dashed_in_their_uavs_colour():
    env, snaps = _episode("avoid_v0", steps=2)
    snap = dict(snaps[-1])
    n_obs = int((snap["circle_kind"] == "obstacle").sum())
    ax = _axes(snap)
    circles = [p for p in ax.patches if (p.get_gid() or "").startswith("circle:")]
    obst = [p for p in circles if p.get_gid() == "circle:obstacle"]
    goals = [p for p in circles if p.get_gid() == "circle:goal"]
    assert len(obst) == n_obs and len(goals) == 6
    assert all(p.get_fill() for p in obst) and not any(p.get_fill() for p in goals)
    assert all(p.get_linestyle() == "--" for p in goals)

    # With owners given (render_info's `circle_owner`), goal i has UAV i's colour, all different.
    snap["circle_owner"] = np.array([-1] * n_obs + list(range(6)))
    ax = _axes(snap)
    bodies = {ln.get_gid()[5:]: ln.get_color() for ln in ax.lines if (ln.get_gid() or "").startswith("body:")}
    goals = [p for p in ax.patches if p.get_gid() == "circle:goal"]
    from matplotlib.colors import to_rgba

    edge = [tuple(p.get_edgecolor()) for p in goals]
    assert edge == [to_rgba(bodies[f"uav_{i}"]) for i in range(6)]
    assert len(set(edge)) == 6


def test_inactive_encircle_defender_is_not_drawn():
    env = sim.make("encircle_v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.set_active("defender_1", False)
    snap = env.snapshot()
    assert _gids(_axes(snap), "body:") == {"defender_0", "defender_2", "intruder_0"}


# -- a VecEnv with no agents --------------------------------------------------------------------


@settings(max_examples=5, deadline=None)
@given(st.integers(1, 6))
def test_vecenv_with_no_agents_runs_the_scripted_worlds(W):
    kw = dict(n_blue=2, n_red=2, blue_agents=False, red_agents=False, max_steps=8)
    venv = sim.make_vec("dogfight_v0", num_worlds=W, **kw)
    assert venv.agents == [] and venv.n_agents == 0 and venv.obs_dim == 0
    obs = venv.reset(seed=5)
    assert obs.shape == (W, 0, 0) and obs.dtype == np.float32
    core = sim.make_core("dogfight_v0", **kw)
    world = core.reset(5, np.arange(W), np.zeros(W, dtype=np.int64))
    none = np.zeros((W, 0, venv.act_dim), np.float32)
    for _t in range(8):
        obs, rew, term, trunc, info = venv.step(none)
        j = core.tick(world, core.joint_actions(world, [], none))
        world = j.world
        assert obs.shape == (W, 0, 0) and rew.shape == (W, 0) and info["final_obs"].shape == (W, 0, 0)
        assert all(v.shape == (W, 0) for v in info["agent"].values())
        np.testing.assert_array_equal(term, j.terminated)
        np.testing.assert_array_equal(trunc, j.truncated)
        if not info["done"].any():  # the scripted worlds move exactly as the core's own tick
            np.testing.assert_array_equal(venv.world.ent, world.ent)
    assert info["done"].all() and (venv.episodes == 1).all()  # max_steps reached: auto-reset
    with pytest.raises(ValueError, match="expected"):
        venv.step(np.zeros((W, 1, venv.act_dim), np.float32))

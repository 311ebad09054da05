"""`fedmarl watch`: the live view of a running swarm, read off its bus.

Without a browser: the model's decoding of messages into frames and curves, and an observer on
a whole debug swarm's in-memory bus (it sees every episode and round the run writes, and says
nothing on the bus). With one: a real `fedmarl run`, a real `fedmarl watch` and the page in
headless Chromium (selenium), which must get frames that move, curves, and the run's end.
In secure mode the watcher's own certificate lets it read and nothing more.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fedmarl.coordinator import build
from fedmarl.coordinator import plan as planner
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.watch.model import WatchModel
from fedmarl.coordinator.watch.observer import Observer

from fedmarl import cli, keys, wire
from fedmarl import config as fconfig
from fedmarl.bus import MemoryBus, MemoryHub
from tests.coordinator.conftest import ROOT, TINY, sets


def _plan(extra=()):
    return planner.plan_from_config(fconfig.load_config(None, [*TINY, *extra]), None, "run")


def _state(plan, uav, tick, xy, epoch=0):
    sc = plan.scenario
    W, D = plan.config.scenario.worlds, sc.entity_dim
    j = sc.entity_index(uav)
    s = np.zeros((W, D))
    s[:, 0], s[:, 1], s[:, 3] = xy[0], xy[1], 0.5
    s[1, :2] = 99.0  # world 1: not what a frame shows
    msg = wire.StateMsg(
        run=plan.run_id,
        sender=uav,
        tick=tick,
        epoch=epoch,
        state=s,
        obs=np.zeros((W, sc.observation_space(j).shape[0]), np.float32),
        action=np.zeros((W, sc.act_dim), np.float32),
    )
    return keys.state(plan.run_id, uav), wire.encode(msg)


def test_a_state_message_becomes_a_frame_of_world_0():
    plan = _plan()
    m = WatchModel(plan)
    assert m.frame() is None
    assert m.ingest(*_state(plan, "defender_0", 5, (1.5, -2.0)))
    f = m.frame()
    assert [a["name"] for a in f["agents"]] == ["defender_0"]  # only who was heard
    a = f["agents"][0]
    assert (a["x"], a["y"], a["psi"], a["team"], a["alive"]) == (1.5, -2.0, 0.5, "defender", True)
    assert f["tick"] == 5 and f["seq"] == 1
    assert m.ingest(*_state(plan, "intruder_0", 5, (30.0, 4.0)))
    assert m.ingest(*_state(plan, "defender_0", 6, (2.5, -1.0)))
    assert not m.ingest(*_state(plan, "defender_0", 4, (9.0, 9.0)))  # older than what is shown
    f = m.frame()
    assert {a["name"]: (a["x"], a["y"]) for a in f["agents"]} == {"defender_0": (2.5, -1.0), "intruder_0": (30.0, 4.0)}
    assert f["tick"] == 6 and f["seq"] == 3
    # A new epoch restarts the ticks; its states are shown.
    assert m.ingest(*_state(plan, "defender_0", 2, (0.0, 0.0), epoch=1))
    # Refused, as a UAV would refuse them: another's key, a cut payload, a stranger.
    key, data = _state(plan, "defender_1", 7, (0.0, 0.0))
    assert not m.ingest(keys.state(plan.run_id, "defender_2"), data)
    assert not m.ingest(key, data[:-3])
    assert not m.ingest(keys.state("other", "defender_1"), data)
    assert m.screen.drops["sender"] == 1 and m.screen.drops["malformed"] == 1 and m.screen.drops["run"] == 1
    assert m.snapshot()["refused_messages"] == 3


def test_episodes_and_rounds_become_curve_points():
    plan = _plan()
    run, t = plan.run_id, [0.0]
    m = WatchModel(plan, clock=lambda: t[0])
    cols = {c: 0 for c in plan.episode_columns}
    rows = [
        {**cols, "world": w, "episode": k, "status": "done", "end_tick": 40 * k, "mean_return": r, "success": s}
        for w, k, r, s in [(0, 0, -2.0, 0.0), (1, 0, 4.0, 1.0), (0, 1, 1.0, 1.0)]
    ]
    ep = wire.encode(wire.EpisodeReport(run=run, sender="defender_0", rows=rows))
    assert m.ingest(keys.episodes(run, "defender_0"), ep)
    assert not m.ingest(keys.episodes(run, "defender_0"), ep)  # the same rows again: nothing new
    pts, cursor = m.episodes.since(0)
    assert [(p["ret"], p["success"]) for p in pts] == [(-2.0, 0.0), (4.0, 1.0), (1.0, 1.0)]
    assert pts[-1]["ret_avg"] == 1.0 and pts[-1]["success_avg"] == pytest.approx(2 / 3) and cursor == 3
    assert m.episodes.since(cursor) == ([], 3)

    w = {"actor.0.weight": np.ones((4, 4), np.float32)}

    def up(uav, rnd, base):
        msg = wire.LocalUpdate(run=run, sender=uav, group="defender", round=rnd, samples=10, params=w, base_round=base)
        return keys.fed_up(run, "defender", uav), wire.encode(msg)

    def glob(rnd, who, params=w):
        msg = wire.GlobalModel(
            run=run, sender="coordinator", group="defender", round=rnd, params=params, participants=who
        )
        return keys.fed_global(run, "defender"), wire.encode(msg)

    sizes = [len(up(u, 1, -1)[1]) for u in ("defender_0", "defender_1", "defender_2")]
    for u in ("defender_0", "defender_1", "defender_2"):
        m.ingest(*up(u, 1, -1))
    g1 = glob(1, ["defender_0", "defender_1"])  # defender_2's update did not make it
    m.ingest(*g1)
    m.flush()
    assert len(m.rounds) == 0  # it waits for updates still on their way
    t[0] = 1.0
    m.flush()
    (r1,) = m.rounds.since(0)[0]
    assert (r1["round"], r1["accepted"], r1["refused"], r1["heard"], r1["staleness"]) == (1, 2, 1, 3, 0.0)
    assert r1["bytes"] == sum(sizes) + len(g1[1])
    # Round 2: defender_2 still starts from nothing (base -1: one version behind); no quorum
    # in round 3 (an empty model): nothing accepted.
    m.ingest(*up("defender_0", 2, 1))
    m.ingest(*up("defender_2", 2, -1))
    m.ingest(*glob(2, ["defender_0", "defender_2"]))
    m.ingest(*up("defender_1", 3, 2))
    m.ingest(*glob(3, ["defender_1"], params={}))
    t[0] = 2.0
    m.flush()
    r2, r3 = m.rounds.since(1)[0]
    assert (r2["accepted"], r2["refused"], r2["staleness"]) == (2, 0, 0.5)
    assert (r3["accepted"], r3["refused"], r3["new_model"]) == (0, 1, False)
    # The latest model re-sent before an epoch starts is not a round.
    assert not m.ingest(*glob(2, []))
    assert len(m.rounds) == 3


def test_the_end_of_the_run_is_seen():
    plan = _plan()
    m = WatchModel(plan)
    assert m.status() == "waiting"
    m.on_token("coordinator", True)
    assert m.status() == "live"
    bye = wire.Control.of(plan.run_id, "coordinator", wire.Bye(status="completed"))
    m.ingest(keys.ctl(plan.run_id, "coordinator", "bye"), wire.encode(bye))
    assert m.status() == "ended: completed" and m.snapshot()["ended"]
    m2 = WatchModel(plan)
    m2.on_token("coordinator", True)
    m2.on_token("coordinator", False)
    assert m2.status() == "coordinator lost"
    m2.on_summary("failed")
    assert m2.status() == "ended: failed"


class _Recording:
    """A bus that notes every call that would make its holder visible to the swarm."""

    def __init__(self, bus):
        self.bus, self.spoke = bus, []

    def subscribe(self, *a, **kw):
        return self.bus.subscribe(*a, **kw)

    def watch_tokens(self, *a, **kw):
        return self.bus.watch_tokens(*a, **kw)

    def publish(self, key, *a, **kw):
        self.spoke.append(("publish", key))

    def declare_token(self, key):
        self.spoke.append(("token", key))

    def close(self):
        self.bus.close()


def test_an_observer_of_a_debug_swarm_sees_its_episodes_and_rounds_and_says_nothing(tmp_path):
    plan = planner.plan_new(None, TINY, tmp_path / "run", mode="debug")
    hub = MemoryHub()
    buses = [MemoryBus(hub) for _ in range(len(plan.entities) + 1)]
    coord = build.build_coordinator(plan, buses[0])
    agents = [build.build_agent(plan, u, b) for u, b in zip(plan.entities, buses[1:])]
    bus = _Recording(MemoryBus(hub))
    observer = Observer(plan, bus, plan.run_dir, model=WatchModel(plan, round_grace_s=0.0))
    frames = []

    def each_pass():
        observer.poll()
        if observer.model.seq and (not frames or frames[-1]["seq"] != observer.model.seq):
            frames.append(observer.model.frame())
        return False

    drive(coord, agents, stop_check=each_pass)
    observer.poll()
    m = observer.model
    assert bus.spoke == []
    assert hub._tokens.keys() == {keys.alive(plan.run_id, u) for u in ["coordinator", *plan.entities]}
    # Every entity in every frame once all were heard, and they move.
    assert {a["name"] for a in frames[-1]["agents"]} == set(plan.scenario.entities)
    assert len({json.dumps(f["agents"]) for f in frames}) > 10
    with open(plan.run_dir / "episodes.csv", newline="") as f:
        done = [r for r in csv.DictReader(f) if r["status"] == "done"]
    pts = m.episodes.since(0)[0]
    assert sorted((p["world"], p["episode"], p["ret"]) for p in pts) == sorted(
        (int(r["world"]), int(r["episode"]), float(r["mean_return"])) for r in done
    )
    with open(plan.run_dir / "rounds.csv", newline="") as f:
        rounds = list(csv.DictReader(f))
    got = m.rounds.since(0)[0]
    assert [(p["round"], p["accepted"], " ".join(p["participants"])) for p in got] == [
        (int(r["round"]), int(r["accepted"]), r["participants"]) for r in rounds
    ]
    staleness = [float(np.mean([int(x.split(":")[1]) for x in r["staleness"].split()])) for r in rounds]
    assert [p["staleness"] for p in got] == staleness
    assert all(p["bytes"] > 0 for p in got)
    assert m.status() == "ended: completed" and m.screen.dropped == 0
    # A watcher that comes later starts its curves from the run's files.
    late = Observer(plan, MemoryBus(hub), plan.run_dir).model
    assert [(p["world"], p["episode"], p["ret"]) for p in late.episodes.since(0)[0]] == [
        (int(r["world"]), int(r["episode"]), float(r["mean_return"])) for r in done
    ]
    assert [(p["round"], p["accepted"], p["staleness"]) for p in late.rounds.since(0)[0]] == [
        (int(r["round"]), int(r["accepted"]), s) for r, s in zip(rounds, staleness)
    ]


def test_watch_refuses_a_debug_run_and_a_missing_directory(tmp_path, capsys):
    pytest.importorskip("fastapi")
    assert cli.main(["debug", "--quiet", "--out", str(tmp_path / "d"), *sets(TINY, ["run.episodes=2"])]) == 0
    assert cli.main(["watch", str(tmp_path / "d"), "--port", "0"]) == 2
    assert "fedmarl debug" in capsys.readouterr().err
    assert cli.main(["watch", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
    assert cli.main(["watch", str(tmp_path / "d"), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_watch_without_its_extra_says_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "fastapi", None)  # `import fastapi` raises ImportError
    assert cli.main(["watch", str(tmp_path)]) == 2
    assert "pip install 'fedmarl[watch]'" in capsys.readouterr().err


# ---------------------------------------------------------------------------- real processes


def _start_run(out: Path, extra: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "run", "--quiet", "--out", str(out), *sets(TINY, extra)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _start_watch(out: Path) -> tuple[subprocess.Popen, str]:
    """`fedmarl watch OUT --port 0` and the URL it prints (it waits for the run's processes.json)."""
    w = subprocess.Popen(
        [sys.executable, "-m", "fedmarl", "watch", str(out), "--port", "0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line = w.stdout.readline()
    assert line.startswith("watch: http://127.0.0.1:"), (line, w.poll(), w.stderr.read() if w.poll() else "")
    return w, line.split()[1]


def _stop(p: subprocess.Popen, timeout: float = 30) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return p.returncode


def _until(cond, timeout: float, what: str, every: float = 0.2):
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(every)


def _no_observer_in(events_path: Path, members: list[str]) -> None:
    events = [json.loads(x) for x in events_path.read_text().splitlines()]
    joined = {e["uav"] for e in events if e["event"] == "join"}
    assert joined <= set(members), joined
    assert not [e for e in events if e["event"] in ("pause", "loss", "refused")], "the watcher was seen"


def _browser():
    """A headless Chromium through selenium, or a skip saying what is missing."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("the browser test needs selenium (pip install selenium)")
    binary = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    if binary is None or driver is None:
        pytest.skip(
            "the browser test needs Chromium and chromedriver (Debian: apt-get install chromium chromium-driver)"
        )
    opts = Options()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1000"):
        opts.add_argument(a)
    opts.binary_location = binary
    return webdriver.Chrome(options=opts, service=Service(driver))


def test_the_page_shows_a_real_run_live_in_a_browser_and_survives_its_end(tmp_path):
    pytest.importorskip("fastapi", reason="the watch extra (fastapi, uvicorn, websockets) is not installed")
    browser = _browser()  # first: it takes seconds to start on a busy machine
    out = tmp_path / "run"
    run = watch = None
    try:
        run = _start_run(out, ["run.episodes=40"])
        watch, url = _start_watch(out)
        browser.get(url)
        js = "return window.fedmarlWatch"

        def state():
            return browser.execute_script(
                "const w = window.fedmarlWatch; return {frames: w.frames, last: w.last, ended: w.ended,"
                " episodes: w.episodes.length, rounds: w.rounds, status: w.status && w.status.status};"
            )

        everyone = {"defender_0", "defender_1", "defender_2", "intruder_0"}

        def all_heard():
            s = state()
            return s if s["last"] and {a["name"] for a in s["last"]["agents"]} == everyone else None

        first = _until(
            all_heard, 240, "frames on the page with every UAV in them"
        )  # 4 processes start slowly on a loaded 2-core machine
        assert first["status"] == "live"

        def moved():
            s = state()
            if s["last"]["seq"] == first["last"]["seq"]:
                return None
            a = {x["name"]: (x["x"], x["y"]) for x in first["last"]["agents"]}
            b = {x["name"]: (x["x"], x["y"]) for x in s["last"]["agents"]}
            return s if any(a[n] != b[n] for n in a) else None

        later = _until(moved, 30, "positions that change between frames")
        assert later["frames"] > first["frames"] and later["last"]["tick"] > first["last"]["tick"]
        _until(lambda: state()["episodes"] > 0 and state()["rounds"], 120, "curve points")
        output, _ = run.communicate(timeout=400)
        assert run.returncode == 0, output
        end = _until(lambda: (s := state())["ended"] and s, 30, "the run's end on the page")
        assert end["status"] == "ended: completed"
        assert browser.find_element("id", "banner").text.startswith("run ended (completed)")
        # The last frame and the curves stay, and the page still answers, reloaded too.
        assert end["last"]["seq"] >= later["last"]["seq"] and end["episodes"] > 0
        browser.refresh()
        again = _until(lambda: (s := state())["ended"] and s["last"] and s, 30, "the reloaded page")
        assert again["last"]["seq"] == end["last"]["seq"] and again["episodes"] == end["episodes"]
        assert browser.execute_script(js + ".connected") is True
        # What the page drew is what the run wrote: each round's accepted updates.
        with open(out / "rounds.csv", newline="") as f:
            accepted = {int(r["round"]): int(r["accepted"]) for r in csv.DictReader(f)}
        assert again["rounds"] and all(accepted[p["round"]] == p["accepted"] for p in again["rounds"])
        _no_observer_in(out / "events.jsonl", sorted(everyone))
        assert _stop(watch) == 0
    finally:
        browser.quit()
        for p in (run, watch):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


async def _frames(url: str, want: int, timeout: float) -> list[dict]:
    import websockets

    got = []
    async with websockets.connect(url.replace("http://", "ws://") + "ws") as ws:
        info = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert info["type"] == "info"
        deadline = time.monotonic() + timeout
        while len(got) < want and time.monotonic() < deadline:
            m = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if "frame" in m:
                got.append(m["frame"])
    return got


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")
def test_a_secure_run_lets_its_watcher_read(tmp_path):
    pytest.importorskip("fastapi", reason="the watch extra (fastapi, uvicorn, websockets) is not installed")
    out = tmp_path / "run"
    run = watch = None
    try:
        run = _start_run(out, ["run.episodes=40", "transport.secure=true"])
        watch, url = _start_watch(out)
        frames = asyncio.run(_frames(url, 5, 120))
        assert len(frames) == 5 and len({f["seq"] for f in frames}) == 5
        output, _ = run.communicate(timeout=400)
        assert run.returncode == 0, output
        assert (out / "certs" / "observer.pem").is_file()
        _no_observer_in(out / "events.jsonl", ["defender_0", "defender_1", "defender_2", "intruder_0"])
        assert _stop(watch) == 0
    finally:
        for p in (run, watch):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()

"""comm.csv and events.jsonl show each fault: what was lost, when, for how long (issue 16, item 7)."""

from __future__ import annotations

import json

import pytest
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.plan import plan_from_config

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import TINY, drive_with_a_death, rows


def _swarm(tmp_path, extra=()):
    plan = plan_from_config(load_config(None, TINY + list(extra)), tmp_path / "run", "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    return plan, coord, agents


def _events(plan):
    return [json.loads(x) for x in (plan.run_dir / "events.jsonl").read_text().splitlines()]


def test_a_lost_member_its_time_the_pause_and_the_aborted_episodes_are_in_events(tmp_path):
    plan, coord, agents = _swarm(tmp_path, ["run.episodes=12"])
    drive_with_a_death(coord, agents, victim=agents[1], at_pass=150)  # defender_1
    ev = _events(plan)
    loss = next(e for e in ev if e["event"] == "loss" and e["uav"] == "defender_1")
    assert loss["member"] is True and loss["phase"] == "running" and loss["tick"] > 0
    epoch = next(e for e in ev if e["event"] == "epoch" and e.get("left"))
    assert epoch["left"] == ["defender_1"] and epoch["joined"] == []
    assert epoch["members"] == ["defender_0", "defender_2", "intruder_0"]
    assert 0.0 <= epoch["paused_s"] < 60.0 and epoch["time"] >= loss["time"]
    aborted = [
        [int(r["world"]), int(r["episode"])] for r in rows(plan.run_dir / "episodes.csv") if r["status"] == "aborted"
    ]
    assert epoch["aborted"] == len(aborted) > 0 and epoch["aborted_episodes"] == aborted
    first = next(e for e in ev if e["event"] == "epoch")
    assert "paused_s" not in first  # the first epoch followed no halt


def test_comm_csv_says_what_each_link_lost_when_and_for_how_long(tmp_path):
    # team links dark for [2.0, 3.0) s of simulated time; the fed uplink of defender_0 loses all
    plan, coord, agents = _swarm(
        tmp_path,
        [
            "faults.team.blackout_windows=[[2.0, 3.0]]",
            'faults.links=[{src = "defender_0", dst = "coordinator", link_class = "fed", loss_p = 1.0}]',
        ],
    )
    drive_with_a_death(coord, agents, victim=None, at_pass=-1)
    assert coord.status == "completed"
    comm = rows(plan.run_dir / "comm.csv")
    team = [r for r in comm if r["class"] == "team"]
    assert team and all(int(r["sent"]) == int(r["delivered"]) + int(r["dropped"]) + int(r["corrupted"]) for r in comm)
    for r in team:
        assert int(r["dropped_blackout"]) == 20 == int(r["longest_outage_msgs"]), r  # 1 s at 20 ticks/s
        assert float(r["first_loss_s"]) == pytest.approx(2.0) and float(r["last_loss_s"]) == pytest.approx(2.95)
        assert float(r["longest_outage_from_s"]) == pytest.approx(2.0)
        assert float(r["longest_outage_s"]) == pytest.approx(1.0)
    up = next(r for r in comm if r["class"] == "fed" and r["src"] == "defender_0" and r["dst"] == "coordinator")
    assert int(up["delivered"]) == 0 and int(up["dropped_loss"]) == int(up["sent"]) > 0
    assert float(up["longest_outage_from_s"]) == float(up["first_loss_s"])  # lost from its first round on
    clean = next(r for r in comm if r["class"] == "sense")
    assert clean["first_loss_s"] == "" and float(clean["longest_outage_s"]) == 0.0
    rounds = rows(plan.run_dir / "rounds.csv")
    assert rounds and all(int(r["dropped"]) >= 1 and "defender_0" not in r["participants"] for r in rounds)

"""`summary.json`: the run's totals, written atomically when the run ends (or stops)."""

from __future__ import annotations

import numpy as np


def write_summary(plan, coord, wall_s: float) -> dict:
    """Totals from the rows on disk (so a resumed run counts its whole history)."""
    rows = plan.rundir.read_csv("episodes.csv")
    done = [r for r in rows if r.get("status") == "done"]
    success = [plan.scenario.episode_success(r) for r in done]
    returns = [float(r["mean_return"]) for r in done]
    ticks = int(getattr(coord, "final_tick", coord.last_tick)) + 1
    W = plan.config.scenario.worlds
    world_steps = ticks * W  # every world steps once per tick
    session_steps = (ticks - coord.start_tick) * W  # what this invocation ran (a resumed run starts late)
    summary = {
        "run": plan.run_id,
        "scenario": plan.config.scenario.name,
        "algo": plan.config.learner.algo,
        "status": coord.status if coord.status != "running" else "completed",
        "episodes": len(done),
        "aborted": sum(1 for r in rows if r.get("status") == "aborted"),
        "success_rate": float(np.mean(success)) if success else 0.0,
        "mean_return": float(np.mean(returns)) if returns else 0.0,
        "last_100_return": float(np.mean(returns[-100:])) if returns else 0.0,
        "last_100_success": float(np.mean(success[-100:])) if success else 0.0,
        "rounds": coord.rounds_done,
        "members": list(coord.members),
        "ticks": int(ticks),
        "worlds": W,
        "world_steps": world_steps,
        "wall_s": round(float(wall_s), 3),
        "world_steps_per_s": round(session_steps / wall_s, 3) if wall_s > 0 else 0.0,
        "ticks_per_s": round(session_steps / W / wall_s, 3) if wall_s > 0 else 0.0,
    }
    # Steady state, start-up excluded: each UAV timed its own ticks from first to last.
    per_uav = [
        d["ticks_run"] / d["run_wall_s"]
        for d in getattr(coord, "_done", {}).values()
        if d.get("run_wall_s") and d.get("ticks_run")
    ]
    if per_uav:
        tps = float(np.median(per_uav))
        summary["steady_ticks_per_s"] = round(tps, 3)
        summary["steady_world_steps_per_s"] = round(tps * W, 3)
        summary["tick_ms"] = round(1e3 / tps, 4)
        # Own work per tick (publish, judge, view, act, step, learn) vs the rest of the tick,
        # which is waiting for the others: the synchronization cost.
        compute = [
            d["compute_s"] / d["ticks_run"]
            for d in coord._done.values()
            if d.get("compute_s") is not None and d.get("ticks_run")
        ]
        if compute:
            summary["compute_ms"] = round(1e3 * float(np.median(compute)), 4)
            summary["compute_ms_max"] = round(1e3 * float(np.max(compute)), 4)
    plan.rundir.write_json("summary.json", summary)
    return summary

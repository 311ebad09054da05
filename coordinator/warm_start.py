"""`run.init_from`: a new run's learners start their acting networks from a trained policy.

A curriculum in one key: train encircle at 2v1, then start 3v1 from its actors (with
``scenario.obs_teammates`` pinned so both observe the same number of teammates). The source is
anything ``fedmarl eval`` flies (a run directory, a directory of learner checkpoints, one
checkpoint), and its policies are handed out as eval hands them out: a UAV of the source flies
its own, any other the k-th mod n of its team's (``fedmarl.coordinator.experiments.evaluate.assign``).
Only the acting network (and its target copy) is taken: critics, optimizers and replay start
fresh, since the critics' inputs (the joint state and actions) change with the team size.
"""

from __future__ import annotations

from fedmarl.config import ConfigError

KEY = "run.init_from"


def initial_policies(plan) -> dict:
    """``{learning UAV: agents.policy.Policy}`` of ``plan.config.run.init_from``; ConfigError
    naming the key when the source is missing, or one of its policies does not fit this run.
    Loaded once per plan (~0.8 s for an encircle run), then kept on it for every UAV it builds."""
    if plan.initial_policies is None:
        plan.initial_policies = _load(plan)
    return plan.initial_policies


def _load(plan) -> dict:
    from fedmarl.coordinator import assemble
    from fedmarl.coordinator.experiments import evaluate

    from fedmarl import config as fconfig

    path = plan.config.run.init_from
    try:
        src = evaluate.resolve_source(path)
        trained = assemble.plan_from_config(fconfig.load_config(src.run_dir / "config.toml"), None, "debug")
        have = evaluate.trained_policies(src, trained, "uav")
    except FileNotFoundError as exc:
        raise ConfigError(KEY, str(exc)) from exc
    if trained.config.learner.algo != plan.config.learner.algo:
        raise ConfigError(
            KEY,
            f"{path} was trained with learner.algo {trained.config.learner.algo!r}, this run is {plan.config.learner.algo!r}",
        )
    try:
        given = evaluate.assign(plan, trained, have)
    except ConfigError as exc:
        raise ConfigError(KEY, f"{path}: {exc}") from exc
    out = {}
    for uav, loaded in given.items():
        want = int(plan.scenario.observation_space(plan.scenario.entity_index(uav)).shape[0])
        if loaded.policy.obs_dim != want:
            raise ConfigError(
                KEY,
                f"{uav} observes {want} values here but {loaded.origin} was trained on {loaded.policy.obs_dim}; "
                "pin scenario.obs_teammates / scenario.obs_intruders to the same counts in both runs",
            )
        out[uav] = loaded.policy
    return out

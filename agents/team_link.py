"""Who is cut off from their team's data link at a tick: the referee's mask for the team terms.

A scenario with team-level reward terms that need the team's link (``Scenario.team_link_rewards``:
dogfight_v0's focus fire, target share and spread, after the paper's GroupTactics, which "omits
collective reward signals during link failures") gets from the runtime, with the joint truth,
``cut_off [W, E]`` bool. Every process referees every entity, so every process must compute the
same mask for every fighter, its own and the others': it is a pure function of the run's fault
model (run seed, link, message index, simulated send time) and the joint truth, nothing a
process keeps from its own history.

Definition: at tick ``t`` in world ``w``, an alive entity ``i`` is cut off when it has an alive
teammate there and none of its alive teammates' state messages of tick ``t`` reaches it on the
``team`` link. A message reaches unless :meth:`fedmarl.faults.FaultModel.reaches` says it does not
(dropped by a partition, a blackout or a loss, or corrupted: what the view never shows either).
The message index and send time are the view's (``fedmarl.agents.view``): the tick ``t`` and ``t·dt``.

- Latency alone does not cut a link: a late message still arrives (the referee runs on the
  joint truth, which the barrier delivers; only the view waits).
- Bandwidth-queue tail drops do not count: whether a message fits the queue depends on every
  earlier message's size and time on that link, which only the receiver's stateful ``Link``
  holds (and a process that joined at a later epoch starts it afresh), so no other process
  could reproduce it. The referee's mask must be common knowledge; a queue drop stays what it
  is, a loss for that receiver's view.
- Alive means in ``S(t)`` (``Scenario.alive`` and active, the joint truth the messages of ``t``
  carry): a shot-down or departed teammate has no team data to lose. A fighter that is not
  alive itself, or has no alive teammate, is not cut off (it has no team terms to withhold).
- One decision per (teammate, tick) for all W worlds: one state message carries every world.
"""

from __future__ import annotations

import numpy as np


class TeamLinks:
    """The cut-off mask of every process entity of ``scenario``, tick by tick.

    Args:
        scenario: a ``sim`` Scenario; only one with ``team_link_rewards`` gets a mask.
        fault_model: the run's ``fedmarl.faults.FaultModel`` (``None``: perfect links, no mask).
        dt: seconds per tick (the send time of the messages of tick ``t`` is ``t * dt``).
    """

    LINK = "team"

    def __init__(self, scenario, fault_model, dt: float):
        self.sc, self.model, self.dt = scenario, fault_model, float(dt)
        self.names = list(scenario.entities)
        teams, procs = scenario.teams, list(scenario.process_entities)
        # (receiver, its teammates) for every receiver with a link that may drop something;
        # empty when the scenario reads no mask or every team link is perfect: then no mask at all.
        self._listeners: list[tuple[int, list[int]]] = []
        if fault_model is not None and getattr(scenario, "team_link_rewards", False):
            for i in procs:
                mates = [j for j in procs if j != i and teams[j] == teams[i]]
                if any(not fault_model.never_drops(self.names[j], self.names[i], self.LINK) for j in mates):
                    self._listeners.append((i, mates))

    @property
    def active(self) -> bool:
        """Whether a mask can ever be given (the scenario reads one and some team link drops)."""
        return bool(self._listeners)

    def cut_off(self, tick: int, now) -> np.ndarray | None:
        """``[W, E]`` bool for the judgement of ``tick`` on the joint truth ``now`` (S(t), before
        the referee), or ``None`` when nobody is cut off (the referee's every-link-up path)."""
        if not self._listeners:
            return None
        model, names, send_s = self.model, self.names, tick * self.dt
        alive = _world_bits(np.asarray(self.sc.alive(now), dtype=bool) & now.active)
        out = None
        for i, mates in self._listeners:
            unheard = 0  # the worlds where i is alive with an alive teammate, until one is heard
            for j in mates:
                unheard |= alive[j]
            unheard &= alive[i]
            # A teammate heard clears the worlds it is alive in; the first usually clears them
            # all, so most links are never asked (asking them would not change the answer).
            for j in mates:
                if not unheard:
                    break
                if unheard & alive[j] and model.reaches(names[j], names[i], self.LINK, tick, send_s):
                    unheard &= ~alive[j]
            if unheard:
                if out is None:
                    out = np.zeros(now.active.shape, dtype=bool)
                out[:, i] = [(unheard >> w) & 1 for w in range(out.shape[0])]
        return out


def _world_bits(mask: np.ndarray) -> list[int]:
    """``mask [W, E]`` bool as one Python int per entity, bit ``w`` set where ``mask[w, e]``: the
    per-tick loop above works on these (a few numpy calls on tiny arrays cost more than it)."""
    E = mask.shape[1]
    packed = np.packbits(mask, axis=0, bitorder="little").T.tobytes()  # E rows of ceil(W / 8) bytes
    n = len(packed) // E if E else 0
    return [int.from_bytes(packed[e * n : (e + 1) * n], "little") for e in range(E)]

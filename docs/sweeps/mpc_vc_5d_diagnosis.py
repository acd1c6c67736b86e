"""Issue 20: why the post-hoc shield still intervenes under ``mpc-vc`` on crossing-5d.

Runs ``mpc-vc`` (or the ego named by ``--ego``) on the first ``--trials`` kept starts of the
Table 1 protocol (``--seed``) against one opponent and logs, for every step on which the
post-hoc shield intervened: the shield's reason and its Q of the MPC's control, the plan's
status, slack and constraint record, whether the state reads the avoid branch, and three
independent answers computed with the shield's own value source (``GridValueSource.q_value``):

* ``box_best``: the best one-step Q over a 41 x 41 grid of the ego control box (controls that
  keep the next speed in [0, 20], the MPC's state bound): is there a control the shield would
  certify at all?
* ``fallback_q``: Q of the fallback (the lattice argmax the shield switches to);
* ``plain``: the status of a cold plain MPC solve at the same state (does the constrained
  solve fail where the plain one does?).

Categories printed (each intervention in exactly one):

* ``error/certifiable``, ``error/uncertifiable``: the solve failed (``PLANNER_ERROR``), with or
  without a certifiable control in the box;
* ``slack/uncertifiable``: solved with slack > 0 and no control in the box meets the margin
  (no one-step constraint can avoid the intervention: the state was entered earlier);
* ``slack/certifiable``: solved with slack > 0 although a control meets the margin (a local
  solution of the kinked rows);
* ``satisfied/mismatch``: solved, the rows say Q >= margin, the shield says otherwise.

Run from the repository root (pinned, niced)::

    nice -n 10 taskset -c 1 python docs/sweeps/mpc_vc_5d_diagnosis.py --trials 200 --seed 1

Results: docs/value_constraint.md ("Why the post-hoc layer still intervenes").
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

import games
from dgshield.commands.table1 import draw_trials
from dgshield.registry import make_ego, make_opponent, make_value_source
from games.joint import JointState
from games.simulate import simulate
from games.termination import step_outcome
from learned_values import grid_values
from planners import MPCConfig, MPCPlanner, crossing_problem
from shield.reasons import Reason


class Recorder:
    """Wraps a ``ShieldedPolicy`` whose nominal is a ``PlannerPolicy``; keeps, per step and
    running trial, the state, the shield's decision and the plan."""

    def __init__(self, ego):
        self.ego, self.rows = ego, []

    def reset(self, scenario, initial, trials, seed):
        self.scenario, self.trials = scenario, np.asarray(trials)
        self.ego.reset(scenario, initial, trials, seed)

    def observe(self, z, opponent_action, active=None):
        self.ego.observe(z, opponent_action, active)

    def act(self, z, step):
        decision = self.ego.act(z, step)
        shield = self.ego.last_decision
        plans = self.ego.nominal.last_plans()
        ended = step_outcome(self.scenario.margins, np.asarray(z.physical)).ended
        for i in np.flatnonzero(~ended):
            plan = plans[i]
            rec = plan.value_constraint
            self.rows.append(dict(
                trial=int(self.trials[i]), step=int(step), physical=z.physical[i].tolist(),
                belief=z.belief[i].tolist(), reason=Reason(int(shield.reason[i])).name,
                shield_q=float(shield.nominal_value[i]), status=plan.status.value,
                source=plan.source.value, u0=plan.u0.tolist(),
                control=np.asarray(decision.control[i]).tolist(),
                slack=None if rec is None else float(rec.slack),
                model_q=None if rec is None else float(rec.value),
                satisfied=None if rec is None else bool(rec.satisfied),
                iterations=int(plan.iterations)))
        return decision


def box_controls(scenario, n=41):
    lo, hi = scenario.dynamics.ego.control_lower, scenario.dynamics.ego.control_upper
    a, w = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    return np.stack([a.ravel(), w.ravel()], axis=1)


def analyse(scenario, rows, margin):
    source = make_value_source("deception-game", scenario).value_function
    grid = box_controls(scenario)
    dt = scenario.dt
    plain = MPCPlanner(crossing_problem(scenario), MPCConfig(compiled=True))
    from planners import opponent_parameters, predict_opponent

    out = []
    for row in rows:
        if row["reason"] == "CERTIFIED":
            continue
        z = JointState(np.array(row["physical"])[None], np.array(row["belief"])[None])
        v = row["physical"][2]
        keep = (v + dt * grid[:, 0] >= -1e-9) & (v + dt * grid[:, 0] <= 20 + 1e-9)
        u = grid[keep]
        many = JointState(np.repeat(z.physical, len(u), 0), np.repeat(z.belief, len(u), 0))
        q = source.q_value(many, u)
        best = float(np.nanmax(q))
        fb = source.control(z)
        fb_q = float(source.q_value(z, fb)[0])
        avoid = bool(source.values.outside(source.baseline, z)[0])
        P = opponent_parameters(predict_opponent(scenario, z, 20))[0]
        plain_plan = plain.plan(z.physical[0, :3], parameters=P)
        plain_q = float(source.q_value(z, plain_plan.u0[None])[0])
        certifiable = best >= margin
        if row["reason"] == "PLANNER_ERROR":
            cat = "error/" + ("certifiable" if certifiable else "uncertifiable")
        elif row["slack"] is not None and row["slack"] > 1e-6:
            cat = "slack/" + ("certifiable" if certifiable else "uncertifiable")
        elif row["satisfied"]:
            cat = "satisfied/mismatch"
        else:
            cat = "other"
        out.append(dict(row, box_best=best, fallback_q=fb_q, avoid=avoid,
                        state_value=float(source.value(z)[0]),
                        plain_status=plain_plan.status.value, plain_q=plain_q, category=cat))
    return out


def ego_options(text: str) -> dict:
    """``make_ego`` options from JSON; ``"config"`` (a dict) becomes ``MPCConfig(compiled=True,
    **config)``."""
    from planners import MPCConfig

    options = json.loads(text)
    if "config" in options:
        options["config"] = MPCConfig(**{"compiled": True, **options["config"]})
    return options


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--opponent", default="belief-adversary")
    ap.add_argument("--ego", default="mpc-vc")
    ap.add_argument("--options", default="{}", help="make_ego options (JSON)")
    ap.add_argument("--json", default=None, help="write every intervention's row here")
    args = ap.parse_args()
    scenario = games.scenario("crossing-5d")
    ids, initial, _, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                                     trials=args.trials, seed=args.seed, accept_margin=0.02)
    ego = make_ego(args.ego, scenario, **ego_options(args.options))
    recorder = Recorder(ego)
    result = simulate(scenario, recorder, make_opponent(args.opponent, scenario),
                      seed=args.seed, trials=ids, initial=initial, record=False)
    margin = float(ego.shield.config.margin)
    print(f"{args.ego} vs {args.opponent}, {args.trials} trials seed {args.seed}: steps "
          f"{len(recorder.rows)}, failures {int(result.failed.sum())}, interventions "
          f"{int(result.intervention_steps.sum())}")
    print("reasons:", dict(collections.Counter(r["reason"] for r in recorder.rows)))
    print("statuses:", dict(collections.Counter(r["status"] for r in recorder.rows)))
    out = analyse(scenario, recorder.rows, margin)
    print("categories:", dict(collections.Counter(r["category"] for r in out)))
    for cat in sorted({r["category"] for r in out}):
        part = [r for r in out if r["category"] == cat]
        px = np.array([r["physical"][0] for r in part])
        statuses = dict(collections.Counter(r["status"] for r in part))
        print(f"  {cat}: {len(part)}; statuses {statuses}"
              f"; plain MPC {dict(collections.Counter(r['plain_status'] for r in part))}; avoid "
              f"branch {sum(r['avoid'] for r in part)}; box best median "
              f"{np.median([r['box_best'] for r in part]):.3f}; fallback Q median "
              f"{np.median([r['fallback_q'] for r in part]):.3f}; p_x median {np.median(px):.1f} "
              f"(10-90 % {np.percentile(px, 10):.1f}-{np.percentile(px, 90):.1f}); trials "
              f"{len({r['trial'] for r in part})}")
    # the step before each run of interventions: was its control's Q on the margin?
    by_key = {(r["trial"], r["step"]): r for r in recorder.rows}
    before = [by_key.get((r["trial"], r["step"] - 1)) for r in out
              if r["category"].endswith("uncertifiable")
              and by_key.get((r["trial"], r["step"] - 1), {}).get("reason") == "CERTIFIED"]
    if before:
        q = np.array([b["shield_q"] for b in before])
        print(f"uncertifiable runs entered after a certified step: {len(before)}; that step's Q "
              f"median {np.median(q):.4f}, share within 0.01 of the margin "
              f"{np.mean(q <= margin + 0.011):.2f}, 10-90 % {np.percentile(q, 10):.3f}-"
              f"{np.percentile(q, 90):.3f}")
        v = np.array([r["state_value"] for r in out if r["category"].endswith("uncertifiable")])
        print(f"V at uncertifiable states: median {np.median(v):.3f}, share >= margin "
              f"{np.mean(v >= margin):.2f}")
    per_trial = collections.Counter(r["trial"] for r in out)
    print("interventions per intervened trial:", sorted(per_trial.values(), reverse=True)[:20],
          f"({len(per_trial)} trials)")
    # runs: consecutive intervention steps of one trial
    runs, last = [], {}
    for r in sorted(out, key=lambda r: (r["trial"], r["step"])):
        if last.get(r["trial"]) == r["step"] - 1:
            runs[-1] += 1
        else:
            runs.append(1)
        last[r["trial"]] = r["step"]
    print("run lengths:", dict(sorted(collections.Counter(runs).items())))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"interventions": out, "steps": recorder.rows}, fh)


if __name__ == "__main__":
    main()

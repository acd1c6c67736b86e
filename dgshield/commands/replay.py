"""``dgshield replay``: an animation (GIF or MP4) of one trial recorded by ``compare``."""

from __future__ import annotations

from pathlib import Path

NAME = "replay"
HELP = "animate one recorded trial of a compare run (GIF, or MP4 with ffmpeg)"


def add_arguments(parser) -> None:
    parser.add_argument("results", metavar="RESULTS",
                        help="trajectories file written by dgshield compare --plot DIR (in DIR) "
                             "or --save-trajectories PATH.npz")
    parser.add_argument("--trial", type=int, default=0,
                        help="trial number to animate, 0 to trials-1 (default 0)")
    parser.add_argument("--ego", default=None,
                        help="the pair's ego policy (default: the file's only one)")
    parser.add_argument("--opponent", default=None,
                        help="the pair's opponent (default: the file's only one)")
    parser.add_argument("--out", default=None, metavar="FILE.gif|FILE.mp4",
                        help="animation file; MP4 needs ffmpeg (default: next to RESULTS, "
                             "named after the pair and trial, .gif)")
    parser.add_argument("--fps", type=int, default=10, help="frames per second (default 10)")


def _pick(names: list[str], wanted: str | None, what: str) -> str:
    if wanted is not None:
        if wanted not in names:
            raise ValueError(f"{what}: expected one of {', '.join(names)}, got {wanted!r}")
        return wanted
    if len(names) != 1:
        raise ValueError(f"{what}: the file has several ({', '.join(names)}); choose one with "
                         f"--{what}")
    return names[0]


def run(args) -> int:
    from ..animation import write_animation
    from ..trajectories import load_trajectories

    saved = load_trajectories(args.results)
    ego = _pick(sorted({e for e, _ in saved.results}), args.ego, "ego")
    opponent = _pick(sorted({o for e, o in saved.results if e == ego}), args.opponent,
                     "opponent")
    result = saved.results[(ego, opponent)]
    if not 0 <= args.trial < result.num_trials:
        raise ValueError(f"trial: expected a number in [0, {result.num_trials}), got {args.trial}")
    out = args.out
    if out is None:
        out = Path(args.results).with_name(
            f"{saved.scenario_name}_{ego}_vs_{opponent}_trial{args.trial}.gif")
    path = write_animation(saved.scenario(), result, out, trial=args.trial,
                           title=f"{ego} vs {opponent}", fps=args.fps)
    print(f"animation written to {path} ({int(result.end_step[args.trial]) + 1} frames)")
    return 0

"""
``sb3-selfreflect paper``: the paper's experiment in simulation (VisualHoming-v0): goal
identification, one exploratory run, the deep features, 30 training episodes of SelfReflectAC
with self-reflection, 5 cool-down episodes without learning. Prints the per-episode table and the
three stage averages (Fig. 3), writes the figures, the records and TensorBoard logs.

    sb3-selfreflect paper --seed 0 --out runs/paper --json runs/paper/seed_0.json
"""

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from sb3_selfreflect.experiments.protocol import (
    ALGORITHMS,
    REFLECTION_PRESET,
    ProtocolConfig,
    protocol_world,
    run_protocol,
)


def parser() -> argparse.ArgumentParser:
    """The command's flags."""
    parser = argparse.ArgumentParser(
        prog="sb3-selfreflect paper", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), help="folder for figures, model, logs")
    parser.add_argument("--json", type=Path, help="also write the per-episode records and stages here")
    parser.add_argument("--algo", choices=ALGORITHMS, default="selfreflect_ac")
    parser.add_argument("--no-reflection", action="store_true", help="the ablation: no reflect, no rewind")
    parser.add_argument(
        "--paper-configuration",
        action="store_true",
        help="SelfReflectAC as the paper's equations write it (sigmoid critic, shifted reward) instead of its defaults",
    )
    parser.add_argument("--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides: layout=block")
    return parser


def main(argv: list[str]) -> None:
    """Run one seed of the protocol and say where its files are."""
    args = parser().parse_args(argv)
    # The protocol's reflection; the paper's configuration reflects as the paper does (eq. 17).
    reflection: dict[str, Any] | None = dict(REFLECTION_PRESET) if not args.paper_configuration else {}
    if args.no_reflection or args.algo != "selfreflect_ac":
        reflection = None
    world = protocol_world(args.world)
    config = ProtocolConfig(
        seed=args.seed,
        algo=args.algo,
        env_kwargs=world,
        reflection_kwargs=reflection,
        paper_configuration=args.paper_configuration,
    )
    out = args.out / f"seed_{args.seed}"
    result = run_protocol(config, out)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "episodes.json", args.json)
    print(f"\nrecords:     {args.json or out / 'episodes.json'}")
    print(f"figures:     {out / 'fig3_steps.png'}, {out / 'fig4_parameters.png'}")
    print(f"model:       {out / 'model.zip'} (features: {out / 'features.npz'})")
    print(f"TensorBoard: tensorboard --logdir {out / 'tensorboard'}")
    print(json.dumps({"cooldown_success_rate": result["cooldown_success_rate"]}))

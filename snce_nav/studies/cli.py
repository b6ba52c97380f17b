"""``snce-nav reproduce``: the paper's imitation-learning experiments, end to end, on this stack.

    snce-nav reproduce bc-sweep      # tau x lambda of Social-NCE, chosen on the validation cases
    snce-nav reproduce bc-table      # vanilla / random / Social-NCE on 5k demonstrations (paper, table)
    snce-nav reproduce bc-low-data   # 1k / 2k / 5k / 10k demonstrations (paper, low-data figure: 2k-10k)
    snce-nav reproduce bc-horizon    # horizons 1, 2, 3, 4 and 1-4 (paper, ablation)
    snce-nav reproduce bc-encoder    # vanilla / Social-NCE with our inputs vs the official code's (ablation)
    snce-nav reproduce bc-schedule   # constant / plateau (the official code's) / cosine learning rate, on val
    snce-nav reproduce bc-table --preset official   # the paper's table in the official code's configuration
    snce-nav reproduce bc-ablation   # official -> ours one departure at a time, on val; both ends on test
    snce-nav reproduce bc-weights    # ours' Social-NCE with its λ, τ and with the official code's, on val
    snce-nav reproduce covariate-shift   # robot-human distances of the expert, bc-vanilla and bc-snce
    snce-nav reproduce bc-second-expert --seeds 0 1 2 --reuse-results   # official on a second SARL expert's demos
    snce-nav reproduce bc-paper-data --seeds 0 1 2 --reuse-results      # official on 5k demos, no hold-out

Each experiment: collect the SARL demonstration bag if it is missing (``snce-nav collect --policy sarl
--episodes 10000 --noise 0.2 --phase train``), train every configuration and seed with
``snce-nav train-bc`` (``--jobs`` at a time, one torch thread each, the cores shared by the key kernels,
or with ``--ray [ADDRESS]`` as tasks of a Ray cluster, ``snce_nav.jobs.sweep`` and docs/scale.md;
a run whose ``run.json`` exists is reused, so an interrupted experiment resumes and experiments share
runs; a run directory's name is its key fields and a hash of its whole configuration, and a directory
holding another configuration is refused, never overwritten), copy each run's ``run.json`` (with every
case of every evaluated checkpoint) to ``<results>/runs/<run name>.json``, then write
``docs/results/<experiment>.md`` (table and commands), ``.json`` (every number) and
``.png``, and rewrite the results index ``docs/results/README.md`` (when ``--results`` lies in ``--index``).

    snce-nav reproduce report        # only rewrite docs/results/README.md from the committed report JSON
    snce-nav reproduce bc-table --preset official --report-only   # the report from <results>/runs/ only

The index has one row per report JSON under ``--index`` (the reports of ``snce-nav reproduce`` and the
``--json`` of ``snce-nav eval-checkpoints``): its configurations, collision and reward, and the command
that made it.

Protocol (paper, ``snce_nav.eval.protocol``): the last 10 checkpoints of each run evaluated on the 500
test cases, reported as mean ± std over those checkpoints pooled over the seeds. With ``--epochs E`` the
checkpoints are taken every E/40 epochs, so the last 10 always cover the last quarter of training (every
5 epochs at E = 200). Reports of runs evaluated case by case (every run of this version) also give 95 %
intervals, a bootstrap over seeds and cases (``snce_nav.eval.stats``), and each method's difference to
vanilla (bc-table) or to the previous row (bc-ablation, bc-weights) as a paired interval.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from snce_nav.flags import add_flags, flag_values
from snce_nav.jobs.sweep import add_ray_argument
from snce_nav.studies.args import CAUSES, EXPERIMENTS, ReproduceArgs
from snce_nav.studies.index import write_index
from snce_nav.studies.results import inside


def run_experiment(experiment: str, args: ReproduceArgs, ray: str | None = None) -> int:
    """Run ``experiment`` (one of ``EXPERIMENTS``, rl-online, rl-offline or report) with the options ``args``;
    ``ray``: ``--ray``'s address, or None to run here."""
    index = Path(args.index)
    if args.reuse_results and not experiment.startswith("bc-"):
        raise ValueError(f"--reuse-results goes with the bc-* experiments, not with {experiment}")
    if args.test and experiment not in CAUSES:
        raise ValueError(f"--test goes with {' and '.join(CAUSES)} (the other studies name their phases), not with "
                         f"{experiment}")
    expert = [f for f in ("expert_seed", "expert_episodes", "expert_quick")
              if getattr(args, f) != ReproduceArgs.__dataclass_fields__[f].default]
    if expert and experiment != "bc-second-expert":
        raise ValueError(f"--{expert[0].replace('_', '-')} goes with bc-second-expert, not with {experiment}")
    if experiment == "report":
        print(f"wrote {write_index(index, args.index)}")
        return 0
    if experiment == "rl-online":
        from snce_nav.studies.rl_online import reproduce_rl_online

        return reproduce_rl_online(args, ray)
    if experiment == "bc-dagger":
        from snce_nav.studies.bc_dagger import reproduce_bc_dagger

        return reproduce_bc_dagger(args, ray)
    if experiment in CAUSES:
        from snce_nav.studies.bc_causes import reproduce_causes

        return reproduce_causes(experiment, args, ray)
    if experiment == "rl-offline":
        from snce_nav.studies.rl_offline import reproduce_rl_offline

        return reproduce_rl_offline(args, ray)
    if experiment == "covariate-shift":
        from snce_nav.studies.covariate_shift import covariate_shift

        print(f"wrote {covariate_shift(Path(args.results), report_only=args.report_only, runs=Path(args.runs))}")
        if inside(Path(args.results), index):
            print(f"wrote {write_index(index, args.index)}", flush=True)
        return 0
    from snce_nav.studies.bc import reproduce_bc

    return reproduce_bc(experiment, args, ray)


def reproduce(ns: argparse.Namespace) -> int:
    """The command: its options read into ``ReproduceArgs`` once, here."""
    return run_experiment(ns.experiment, ReproduceArgs(**flag_values(ReproduceArgs, ns)), ns.ray)


def register(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="regenerate the paper's imitation experiments (docs/results)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=[*EXPERIMENTS, *CAUSES, "bc-dagger", "rl-online", "rl-offline", "report"],
                   help="an experiment, or report: only rewrite the index (--index) from its report JSON")
    add_flags(p, ReproduceArgs)
    add_ray_argument(p, "the train-bc / train-rainbow / collect runs")
    p.set_defaults(func=reproduce)


__all__ = ["register", "reproduce", "run_experiment"]

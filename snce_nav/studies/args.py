"""The options of ``snce-nav reproduce``, typed: built once from the command line (``studies/cli.py``) and
handed to the studies.
"""
from __future__ import annotations

from dataclasses import dataclass

from snce_nav.eval.protocol import EPISODES
from snce_nav.flags import flag
from snce_nav.learn.bc_config import SCHEDULES, BCArgs
from snce_nav.learn.presets import PRESETS
from snce_nav.policies.bc_policy import ENCODERS

EXPERIMENTS = ("bc-table", "bc-low-data", "bc-horizon", "bc-sweep", "bc-encoder", "bc-schedule", "bc-ablation",
               "bc-weights", "covariate-shift")
CAUSES = ("bc-second-expert", "bc-paper-data")  # the imitation gap's causes, separated (studies/bc_causes.py)


@dataclass
class ReproduceArgs:
    """The options of ``snce-nav reproduce`` (besides the experiment)."""

    data: str = flag("data/demos/sarl_train_10k", "demonstration bag (collected if missing)")
    runs: str = flag("runs/reproduce", "where the train-bc runs go")
    results: str = flag("docs/results", "where the report goes")
    index: str = flag("docs/results", "the results directory whose README.md indexes every report in and below "
                                      "it; rewritten after an experiment whose --results lies in it")
    epochs: int = flag(200, "train-bc --epochs; the last 10 checkpoints, every epochs/40, are evaluated")
    seeds: list[int] = flag(default_factory=lambda: [0, 1, 2, 3, 4], help="training seeds of every configuration")
    weight: float = flag(BCArgs.weight, "Social-NCE lambda (and random's)")
    temperature: float = flag(BCArgs.temperature, "tau")
    methods: list[str] | None = flag(None, "only the configurations of these methods (default: all of the "
                                           "experiment's)", nargs="+", choices=["vanilla", "random", "social"])
    demos: int | None = flag(None, "demonstrations for every configuration (default: the experiment's own, 5000; "
                                   "with the presets: theirs)", type=int)
    lr_schedule: str | None = flag(None, "train-bc --lr-schedule for every configuration (default: constant, as in "
                                         "the other studies)", choices=list(SCHEDULES))
    encoder: str | None = flag(None, "train-bc --encoder for every configuration (default: sarl, ours; absolute: "
                                     "the official code's inputs)", choices=list(ENCODERS))
    preset: str | None = flag(None, "bc-table in a preset's configuration (snce_nav/learn/presets.py): official "
                                    "or ours",
                              choices=list(PRESETS))
    eval_episodes: int = flag(EPISODES, "cases per evaluated checkpoint (the protocol's 500; fewer for quick checks)")
    report_only: bool = flag(False, "recompute the report from the run results under <results>/runs/ only "
                                    "(nothing is trained or evaluated)")
    reuse_results: bool = flag(False, "take a run that has no run directory but a result under <results>/runs/ "
                                      "(committed by an earlier sweep) as done, and train the others: a long sweep "
                                      "goes on across machines; a kept run whose checkpoints another run needs "
                                      "trains again")
    jobs: int = flag(2, "train-bc processes at a time (one torch thread each)")
    rl_episodes: int = flag(5000, "rl-online: training episodes of every run (snce_nav/studies/rl_online.py)")
    rl_updates_per_step: int = flag(1, "rl-online: train-rainbow --updates-per-step of every run (the replay ratio); "
                                       "runs of 2 or more are named <variant>_s<seed>_e<E>_ups<U>")
    rl_variants: list[str] | None = flag(None, "rl-online: only these train-rainbow --snce variants (default: all)",
                                         nargs="+", choices=["none", "random", "social"])
    rl_sim_config: str | None = flag(None, "rl-online: train-rainbow --sim-config of every run (quick checks)")
    rl_explore_episodes: int = flag(5000, "rl-offline: free-exploration episodes of each checkpoint of the dataset")
    rl_updates: int = flag(20000, "rl-offline: updates of every offline run")
    rl_transition_shares: list[float] = flag(default_factory=list, nargs="+", type=float,
                                             help="rl-offline: also train at these shares drawn over transitions "
                                                  "(train-rainbow-offline --share-over transitions; runs named "
                                                  "<variant>_t<percent>_s<seed>_u<updates>), beside the "
                                                  "episode shares, and compare the two readings")
    dagger_demos: int = flag(1000, "bc-dagger: initial demonstrations of every run (snce_nav/studies/bc_dagger.py)")
    dagger_iterations: int = flag(5, "bc-dagger: aggregation stages after behavioral cloning")
    dagger_queries: int = flag(500, "bc-dagger: training cases the learner drives in each aggregation stage")
    dagger_first_epochs: int = flag(100, "bc-dagger: epochs of behavioral cloning (stage 0)")
    dagger_epochs: int = flag(20, "bc-dagger: epochs over the aggregated samples in each later stage")
    expert_seed: int = flag(1, "bc-second-expert: train-sarl --seed of the second SARL expert (the shipped one's: 0)")
    expert_episodes: int = flag(10000, "bc-second-expert: demonstrations collected with it (train cases, noise 0.2, "
                                       "as the standard bag)")
    expert_quick: bool = flag(False, "bc-second-expert: train-sarl --quick, a toy expert (smoke tests only)")
    test: bool = flag(False, "bc-second-expert, bc-paper-data: also evaluate every row's checkpoints once on the "
                             "test cases (the rows a table reports; nothing is chosen on them)")
    ship: bool = flag(False, "bc-table (also with --preset ours): copy each method's final checkpoint of the first "
                             "seed to snce_nav/checkpoints with a model card")


__all__ = ["CAUSES", "EXPERIMENTS", "ReproduceArgs"]

"""Every hyperparameter of the learners, with documented defaults; TOML files override them."""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pitfleet.errors import ConfigError
from pitfleet.mine.presets import N_TEST_SETS, TRAIN_TEST_SETS
from pitfleet.ranges import MAX_SEED as _MAX_SEED

if TYPE_CHECKING:
    from pitfleet.env.config import EnvConfig

ALGOS = ("qmix", "vdn", "dqn", "qmix_gmm")
AGENTS = ("gru", "mlp")
"""``LearnConfig.agent``: the agent network's core, recurrent or feed-forward"""
ACTION_HEADS = ("shared", "per_action")
"""``LearnConfig.action_head``: one value per truck beside the site head, or one output per action"""
PRIORS = ("none", "sptf", "suggest")
"""``LearnConfig.prior``: the heuristic a residual Q is anchored to (``sptf``: the env computes its costs;
``suggest``: the choices of the dispatcher ``suggest`` names, which the env appends to the observation)"""
MAX_PRIOR_WEIGHT = 1000.0
"""``prior_beta``, ``prior_l2`` and ``prior_margin``: far above any useful value (Q values are a few units)"""
MAX_GATE_CANDIDATES = 16
"""the most gates ``gate_candidates`` may list (each costs one evaluation after training)"""
MAX_PRIOR_CANDIDATES = 16
"""the most dispatchers ``prior_candidates`` may list (each runs the evaluation grid before training)"""
ALGO_ALIASES = {"gmm_qmix": "qmix_gmm"}
# The GMM's default inputs (see pitfleet.learn.gmm.DEFAULT_FEATURES; repeated here so the config module stays
# free of torch and scikit-learn imports).
_GMM_FEATURES = ("loaded", "max_speed", "fuel", "terrain_road", "terrain_normal", "terrain_hill", "terrain_mud",
                 "target_travel_time", "target_queue")

# Upper bounds of the sizes a user can set (see docs/guide/limits.md): each is far above any useful run and low
# enough that the size, multiplied by the others, cannot overflow or exhaust memory before the estimate of
# ``pitfleet.learn.memory`` refuses the run.
MAX_STEPS = 10**10
"""env steps (and intervals counted in them): 10 billion, thousands of GPU-days at today's rates"""
MAX_EPISODE_STEPS = 1_000_000
"""steps of one episode, window or burn-in (a 2-hour shift at 10 trucks is about 380 steps)"""
MAX_BATCH = 4096
"""episodes or windows per update"""
MAX_BUFFER_MB = 1_048_576.0
"""replay budget: 1 TiB (the memory estimate then checks what is really free)"""
MAX_WIDTH = 4096
"""width of any layer (hidden, embeddings, attention)"""
MAX_GMM_K = 64
"""mixture components (as ``gmm sweep --k``)"""
MAX_GMM_SAMPLES = 10_000_000
"""truck observations per GMM fit (a full-covariance EM pass over them is already minutes)"""
MAX_MINUTES = 525_600.0
"""wall-time budget: a year"""
MAX_SEED = _MAX_SEED
"""seeds (as ``--seed``): the one bound of every seed, :data:`pitfleet.ranges.MAX_SEED`"""


@dataclass(frozen=True)
class LearnConfig:
    """Settings of a training run.

    Attributes:
        algo: ``qmix`` (monotonic mixer with hypernetworks), ``qmix_gmm`` (alias ``gmm_qmix``: QMIX whose
            agent network reads GMM posteriors, see the ``gmm_*`` fields), ``vdn`` (sum mixer) or ``dqn`` (independent
            Q-learning with shared parameters, no mixer).
        steps: env decision steps to train for (summed over the parallel envs).
        max_minutes: stop after this much wall time (0 = no limit); the last round finishes first.
        seed: seed of every random source of the run.
        hours: shift length of a training episode (an 8-hour shift at 10 trucks is a few MB in replay; train
            on shorter shifts).
        decision_window_s: the env's decision window (see docs/guide/env.md; chosen by measurement:
            docs/results/benchmarks.md#decision-window).
        episode_limit: step cap of a training episode; 0 = twice the longest of a few random shifts.
        n_envs: environments run side by side in one process, their agent forward pass batched.
        buffer_mb: replay capacity in megabytes (whole episodes, padded).
        batch_size: episodes (or windows of them) per update.
        window: train on windows of this many steps drawn from stored episodes (0: whole episodes); windows
            give more updates per env step than whole episodes (chosen by measurement:
            docs/results/learning.md#windows-instead-of-whole-episodes).
        burn_in: steps before a window run through the GRU, outside the loss, to warm its state up. No effect
            with ``agent = "mlp"`` (nothing to warm up): such windows are sampled without it
            (``burn_in_steps``), so they cost only their own steps.
        updates_per_round: gradient updates after each round of ``n_envs`` episodes.
        lr: Adam learning rate.
        grad_clip: gradient-norm clip.
        gamma: discount per decision step (``discount = "step"``), or per ``time_unit_s`` of simulated time.
        discount: ``step`` (gamma per step) or ``time`` (gamma ** (elapsed s / time_unit_s): semi-MDP, so a
            ton delivered later is worth less however many decisions other trucks make meanwhile; chosen by
            measurement: docs/results/learning.md#discounting-by-simulated-time).
        sensing_radius_cells: the env's sensing radius during training (inf: every truck sees every site's
            queue, as a fleet management system does; chosen by measurement:
            docs/results/learning.md#full-observation).
        wait_action: the env's ``wait_action`` during training: whether a free truck may choose NOOP (hold a
            minute) (chosen by measurement: docs/results/learning.md#free-trucks-may-not-hold).
        reward_per_ton, penalty_per_wait_min, penalty_per_litre: the env's reward weights during training
            (see docs/guide/env.md): reward per ton delivered, cost per truck-minute spent queueing or held in
            traffic, cost per litre of fuel (the waiting cost was chosen by measurement:
            docs/results/learning.md#a-cost-for-waiting).
        time_unit_s: the time unit of the semi-MDP discount.
        td_lambda: 0 for one-step targets, else TD(lambda) returns (chosen by measurement:
            docs/results/learning.md#td-lambda-and-frequent-target-copies).
        double_q: double-Q targets (online argmax, target evaluation, both masked).
        target_policy: the policy whose value the TD targets bootstrap on at the next step: ``greedy`` (Q
            learning: the best next action, ``double_q`` picks it) or ``prior`` (policy evaluation of the
            heuristic: the next action is the one the prior picks, so Q learns "take this action, then follow
            the heuristic" and acting greedily on it is one step of policy improvement over the heuristic;
            no maximum, so no maximisation bias compounds; needs a ``prior``).
        td_weight: weight of the TD loss (1: reinforcement learning; 0: none, so a residual prior's correction
            learns only from the margin loss towards ``prior_teacher``'s labels: distillation of the teacher,
            DAgger-style, on the states the learner's own epsilon-greedy policy visits; needs a prior, a
            margin and a teacher).
        target_update: ``hard`` (copy every ``target_interval`` updates) or ``soft`` (Polyak with ``tau``).
        target_interval: updates between hard target copies.
        tau: soft target rate.
        eps_start, eps_end, eps_anneal_steps: linear epsilon-greedy schedule over env steps: from 0.3 to
            0.05 over 10,000 steps by default (the prior makes the greedy policy good from the start, so
            exploring around it pays more than acting at random; the ``paper`` recipe anneals from 1 over
            50,000).
        agent: the agent network: ``gru`` (Linear -> ReLU -> GRU cell -> Linear, the paper's) or ``mlp``
            (feed-forward: the GRU cell replaced by Linear -> ReLU, the same inputs and heads, so each step's Q
            reads that step's observation and last action only; with full observation the state is nearly
            Markov). ``mlp`` needs no burn-in (``burn_in`` has no effect), so its windows can be short (e.g.
            ``window = 8``) and its updates much cheaper (docs/results/benchmarks.md#feed-forward-agent).
        hidden: agent network width (of each layer and of the GRU state).
        site_head: add to the linear Q head a term per dispatch action computed from that action's site
            features by one MLP shared by all sites (``networks.SiteHead``); off: the linear head alone
            (chosen by measurement: docs/results/learning.md#the-site-head).
        site_head_width: hidden width of that MLP.
        action_head: ``shared`` (the default) or ``per_action``: what the linear Q head adds beside the site
            head. ``per_action`` (the paper's network) has one output per action, so it can learn a value for
            each site's index ("go to the fourth shovel"), which on another mine's layout names another place:
            a policy trained on test sets 1-6 that sent its trucks to one site's index on test sets 7-12
            delivered a third of the tons (docs/results/learning.md). ``shared`` has one value per truck, added
            to every action, so every action-dependent term comes from the site head, which scores each site
            by its features with the same weights. Without a site head (``site_head = false``, grid mode) the
            head is ``per_action`` either way.
        mixer_embed: QMIX mixing width.
        mixer_attention: QMIX and GMM-QMIX: multi-head self-attention over the trucks' agent-network outputs
            inside the mixer, pooled into the hypernetworks' input (the paper's attention layer between encoding
            and mixing). Training only: acting runs the agent network alone.
        attention_heads, attention_dim: heads and width of that attention (``attention_dim`` must divide by
            the heads).
        hypernet_layers: 1 or 2 layers in the hypernetworks (chosen by measurement:
            docs/results/learning.md#one-layer-hypernetworks).
        hypernet_embed: hidden width of 2-layer hypernetworks.
        agent_id: append a one-hot agent id to the input (off: one network serves any fleet size).
        last_action: append the truck's previous action (one-hot) to the input.
        standardise_rewards: scale rewards by a running standard deviation.
        bc_episodes: teacher episodes for a behaviour-cloning warm start (0 = none; needs a teacher, given
            by the caller, e.g. ``pitfleet train --teacher lp_dispatch``). They also seed the replay buffer.
        bc_epochs: passes over the teacher episodes.
        suggest: heuristic guidance in the observation (off by default, as in the paper): the name of a
            dispatcher whose choice for each deciding truck is appended to its observation; the caller makes
            the dispatcher (``train(..., make_suggester=...)``; ``pitfleet train --suggest NAME``), and a
            checkpoint records the name so evaluation builds the same one. Two limits: a dispatcher that keeps
            its own plan (``lp_dispatch``'s pacing) assumes its choices are carried out, so its later
            suggestions drift when the policy deviates; trucks deciding ahead (the decision window) get no
            suggestion.
        bc_lr: learning rate of the warm start.
        prior: residual Q anchored to a heuristic (``sptf``, the default; ``none`` for the paper's plain
            networks, see ``RECIPES``): ``sptf`` makes each truck's Q of a dispatch
            action ``-prior_beta`` times ``sptf``'s cost of it (the expected completion time of the truck's
            next service there, which the env appends to the observation: ``EnvConfig.prior_features``) plus
            a learned correction whose last layers start at zero, so the untrained greedy policy is ``sptf``
            and moves only where the TD error pushes it. ``suggest``: the same with the dispatcher that
            ``suggest`` names as the heuristic, whatever its rule (e.g. ``lp_dispatch``): the prior's Q is
            ``prior_beta`` for the action it suggests to a deciding truck, 0 for the others, and ``prior_beta``
            for NOOP where it suggests nothing (trucks deciding ahead wait, as ``DispatcherPolicy`` has them
            do), so the untrained greedy policy is that dispatcher. ``none``: the plain network.
        prior_beta: Q units per ``prior_scale_s`` (10 minutes) of cost: about what ten minutes of one
            truck's hauling are worth in reward (0.01 per ton at about 700 t per truck-hour is 1.2; queueing
            costs 0.5 more), so the prior's gaps are on the scale of the TD targets.
        prior_l2: weight of the mean squared correction (over the legal actions of the trained steps) added
            to the loss: keeps the correction small where the TD error gives it no reason to grow. 10 by
            default: at the old 0.01 (and with the margin annealed away) the corrections grew past the prior
            after about 125,000 env steps on difficult at 16 trucks and lost 10% (docs/results/learning.md).
        prior_margin: DQfD's large-margin loss towards the heuristic's action (Hester et al. 2018): Q of
            any other legal action is pushed at least this far below (0: off); its weight falls linearly
            from 1 to 0 over ``prior_margin_steps`` env steps.
        prior_margin_steps: env steps over which the margin loss is annealed away (the default, ``MAX_STEPS``,
            keeps it for any run, as DQfD does).
        prior_teacher: the margin loss's expert (empty: the prior's own choice): the name of a dispatcher
            (e.g. ``rollout``, a lookahead over ``sptf``) that labels the deciding trucks' steps during
            training only, so the network learns where it departs from the prior; acting never calls it. The
            caller passes the dispatcher (``train(..., make_teacher=...)``; ``pitfleet train`` does this).
        prior_gate: acting only (training's epsilon-greedy choice, evaluation, the service): a truck departs
            from the prior's choice only where the learned Q of another action is higher by more than this
            many Q units (0: off, the plain greedy choice). A conservative policy improvement: small learned
            differences, most of them noise, leave the heuristic's choice in place.
        gate_candidates: after training, ``best.pt`` is evaluated again on the evaluation grid with each of
            these gates (Q units) in place of ``prior_gate``, and keeps the one of most tons, ``prior_gate``'s
            own evaluation included (ties keep the smaller gate). The selection a held-out grid makes between
            the learned departures and the heuristic: where they lose, a large gate wins and the policy stays
            on the prior's choice. Empty: no selection. Ignored without a prior; costs one evaluation per
            gate, after the training's ``max_minutes``.
        prior_candidates: before training, each of these dispatchers runs the evaluation grid
            (``eval_test_sets`` x ``eval_seeds``, ``eval_hours``) and the one of most tons becomes the prior:
            ``sptf`` as ``prior = "sptf"``, any other as ``prior = "suggest"`` with ``suggest`` set to it. So a
            run starts from the best of these heuristics on its own mine (``lp_dispatch`` leads on some mines,
            ``auction``, ``sptf`` or the lookaheads ``rollout`` and ``rollout_auction`` on others; a lookahead
            prior makes training steps and the checkpoint's decisions as slow as that lookahead). Empty:
            ``prior`` and ``suggest`` as given. Ignored with
            ``prior = "none"``; the caller passes the dispatchers (``train(..., make_dispatcher=...)``; without
            them ``prior`` is kept, with a log line). A resumed run keeps the prior it chose.
        prior_teacher_fraction: the share of decision steps the teacher labels (the rest keep the prior's
            choice as the margin's expert): an expensive teacher labels only some.
        gmm_k: mixture components (latent operational modes) of ``qmix_gmm`` (the paper's 3, kept after a
            sweep: docs/results/gmm_qmix.md#component-count).
        gmm_covariance: ``full``, ``diag``, ``tied`` or ``spherical``.
        gmm_reg: added to each covariance's diagonal (keeps near-constant features invertible).
        gmm_max_iter: EM iterations per fit.
        gmm_features: observation features the GMM sees, by name (``env.obs_feature_names()``); the default
            is what the paper names: load status, speed, fuel, terrain under the truck, travel time to the
            target, queue at the target.
        gmm_encoder: ``posterior`` (the paper: only the K posteriors -> MLP -> embedding replace the
            observation) or ``posterior+raw`` (embedding beside the raw observation). The site head
            (``site_head``) still reads each action's own site features in both modes: they describe the
            actions, not the truck's state; set ``site_head = false`` for the posterior-only network.
        gmm_embed: width of the posterior embedding.
        gmm_fit_after: the first fit waits for this many truck observations gathered under exploration
            (posteriors read 1/K until then).
        gmm_refit_every: env steps between refits on recent replay samples, warm-started and matched to the
            previous components (0: never refit).
        gmm_samples: truck observations per fit (drawn from the most recent episodes).
        eval_every: env steps between evaluations.
        eval_seeds: seeds of the evaluation shifts (which pick ``best.pt``): by default 10 and 11, never the
            seeds 0-9 that the results report, so the selection does not see the reported shifts.
        eval_test_sets: preset test sets evaluated: by default the training sets 1-6 (unseen shifts of the
            training layouts); the reported test sets 7-12 stay held out.
        eval_hours: shift length of evaluation episodes.
        device: ``auto``, ``cpu`` or ``cuda``.
        threads: torch CPU threads (1 keeps runs reproducible and leaves cores to parallel runs).
    """

    algo: str = "qmix"
    steps: int = 1_000_000
    max_minutes: float = 0.0
    seed: int = 0
    hours: float = 2.0
    decision_window_s: float = 30.0
    episode_limit: int = 0
    n_envs: int = 8
    buffer_mb: float = 512.0
    batch_size: int = 32
    window: int = 64
    burn_in: int = 16
    updates_per_round: int = 16
    lr: float = 5e-4
    grad_clip: float = 10.0
    gamma: float = 0.98
    discount: str = "time"
    time_unit_s: float = 60.0
    sensing_radius_cells: float = math.inf
    wait_action: bool = False
    reward_per_ton: float = 0.01
    penalty_per_wait_min: float = 0.05
    penalty_per_litre: float = 0.0005
    td_lambda: float = 0.8
    double_q: bool = True
    target_policy: str = "greedy"
    td_weight: float = 1.0
    target_update: str = "hard"
    target_interval: int = 50
    tau: float = 0.005
    eps_start: float = 0.3
    eps_end: float = 0.05
    eps_anneal_steps: int = 10_000
    agent: str = "gru"
    hidden: int = 64
    site_head: bool = True
    site_head_width: int = 32
    action_head: str = "shared"
    mixer_embed: int = 32
    mixer_attention: bool = False
    attention_heads: int = 4
    attention_dim: int = 32
    hypernet_layers: int = 1
    hypernet_embed: int = 64
    agent_id: bool = False
    last_action: bool = True
    standardise_rewards: bool = False
    bc_episodes: int = 0
    bc_epochs: int = 30
    bc_lr: float = 1e-3
    suggest: str = ""
    prior: str = "sptf"
    prior_beta: float = 5.0
    prior_l2: float = 10.0
    prior_margin: float = 1.0
    prior_margin_steps: int = MAX_STEPS
    prior_teacher: str = ""
    prior_teacher_fraction: float = 1.0
    prior_gate: float = 0.0
    gate_candidates: tuple[float, ...] = (0.25, 1.0, 4.0)
    prior_candidates: tuple[str, ...] = ("sptf", "auction", "lp_dispatch", "rollout", "rollout_auction")
    gmm_k: int = 3
    gmm_covariance: str = "full"
    gmm_reg: float = 1e-4
    gmm_max_iter: int = 100
    gmm_features: tuple[str, ...] = _GMM_FEATURES
    gmm_encoder: str = "posterior"
    gmm_embed: int = 32
    gmm_fit_after: int = 20_000
    gmm_refit_every: int = 50_000
    gmm_samples: int = 20_000
    eval_every: int = 25_000
    eval_seeds: tuple[int, ...] = (10, 11)
    eval_test_sets: tuple[int, ...] = TRAIN_TEST_SETS
    eval_hours: float = 8.0
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "algo", ALGO_ALIASES.get(self.algo, self.algo))
        checks = [
            ("algo", self.algo in ALGOS, f"one of {', '.join(ALGOS)}"),
            ("seed", 0 <= self.seed <= MAX_SEED, f"a whole number in 0..{MAX_SEED}"),
            ("decision_window_s", 0 <= self.decision_window_s <= 3600, "0 to 3,600 s"),
            ("gmm_k", 1 <= self.gmm_k <= MAX_GMM_K, f"1 to {MAX_GMM_K}"),
            ("gmm_covariance", self.gmm_covariance in ("full", "diag", "tied", "spherical"),
             "full, diag, tied or spherical"),
            ("gmm_reg", self.gmm_reg >= 0, "0 or more"),
            ("gmm_max_iter", 1 <= self.gmm_max_iter <= 100_000, "1 to 100,000"),
            ("gmm_features",
             1 <= len(self.gmm_features) <= 1000 and len(set(self.gmm_features)) == len(self.gmm_features),
             "a non-empty list of at most 1,000 distinct observation feature names"),
            ("gmm_encoder", self.gmm_encoder in ("posterior", "posterior+raw"), "posterior or posterior+raw"),
            ("gmm_embed", 1 <= self.gmm_embed <= MAX_WIDTH, f"1 to {MAX_WIDTH:,}"),
            ("gmm_fit_after", self.gmm_k <= self.gmm_fit_after <= MAX_STEPS, f"gmm_k to {MAX_STEPS:,} observations"),
            ("gmm_refit_every", 0 <= self.gmm_refit_every <= MAX_STEPS,
             f"0 (never) or a number of env steps up to {MAX_STEPS:,}"),
            ("gmm_samples", self.gmm_k <= self.gmm_samples <= MAX_GMM_SAMPLES,
             f"gmm_k to {MAX_GMM_SAMPLES:,} observations"),
            ("steps", 1 <= self.steps <= MAX_STEPS, f"1 to {MAX_STEPS:,} env steps"),
            ("max_minutes", 0 <= self.max_minutes <= MAX_MINUTES, f"0 (no limit) or up to {MAX_MINUTES:,} (a year)"),
            ("hours", 0 < self.hours <= 24 * 7, "positive and at most a week (hours)"),
            ("episode_limit", 0 <= self.episode_limit <= MAX_EPISODE_STEPS,
             f"0 (automatic) or a step cap up to {MAX_EPISODE_STEPS:,}"),
            ("n_envs", 1 <= self.n_envs <= 256, "1 to 256"),
            ("buffer_mb", 0 < self.buffer_mb <= MAX_BUFFER_MB, f"positive and at most {MAX_BUFFER_MB:,} (1 TiB)"),
            ("batch_size", 1 <= self.batch_size <= MAX_BATCH, f"1 to {MAX_BATCH:,}"),
            ("window", 0 <= self.window <= MAX_EPISODE_STEPS,
             f"0 (whole episodes) or up to {MAX_EPISODE_STEPS:,} steps"),
            ("burn_in", 0 <= self.burn_in <= MAX_EPISODE_STEPS, f"0 to {MAX_EPISODE_STEPS:,} steps"),
            ("updates_per_round", 0 <= self.updates_per_round <= 10_000, "0 to 10,000"),
            ("lr", self.lr > 0, "positive"),
            ("grad_clip", self.grad_clip > 0, "positive"),
            ("gamma", 0 < self.gamma <= 1, "in (0, 1]"),
            ("discount", self.discount in ("step", "time"), "step or time"),
            ("time_unit_s", 0 < self.time_unit_s <= 86_400, "positive and at most a day (86,400 s)"),
            ("td_lambda", 0 <= self.td_lambda <= 1, "in [0, 1]"),
            ("target_policy", self.target_policy == "greedy" or (self.target_policy == "prior"
                                                                 and self.prior != "none"),
             'greedy, or prior with a prior other than "none" (it evaluates the prior\'s policy)'),
            ("td_weight", 0 <= self.td_weight <= 1 and (self.td_weight > 0 or (
                self.prior != "none" and self.prior_margin > 0 and bool(self.prior_teacher))),
             'in [0, 1]; 0 only with a prior, prior_margin above 0 and a prior_teacher (nothing else would learn)'),
            ("target_update", self.target_update in ("hard", "soft"), "hard or soft"),
            ("target_interval", 1 <= self.target_interval <= MAX_STEPS, f"1 to {MAX_STEPS:,}"),
            ("tau", 0 < self.tau <= 1, "in (0, 1]"),
            ("eps_end", 0 <= self.eps_end <= self.eps_start <= 1, "0 <= eps_end <= eps_start <= 1"),
            ("eps_anneal_steps", 1 <= self.eps_anneal_steps <= MAX_STEPS, f"1 to {MAX_STEPS:,}"),
            ("mixer_attention", not self.mixer_attention or self.algo in ("qmix", "qmix_gmm"),
             "false for vdn and dqn (they have no hypernetworks to feed)"),
            ("agent", self.agent in AGENTS, f"one of {', '.join(AGENTS)}"),
            ("hidden", 1 <= self.hidden <= MAX_WIDTH, f"1 to {MAX_WIDTH:,}"),
            ("site_head_width", 1 <= self.site_head_width <= MAX_WIDTH, f"1 to {MAX_WIDTH:,}"),
            ("mixer_embed", 1 <= self.mixer_embed <= MAX_WIDTH, f"1 to {MAX_WIDTH:,}"),
            ("attention_heads", 1 <= self.attention_heads <= 64, "1 to 64"),
            ("attention_dim",
             1 <= self.attention_dim <= MAX_WIDTH and self.attention_dim % max(1, self.attention_heads) == 0,
             f"a positive multiple of attention_heads up to {MAX_WIDTH:,}"),
            ("hypernet_layers", self.hypernet_layers in (1, 2), "1 or 2"),
            ("bc_episodes", 0 <= self.bc_episodes <= 10_000, "0 to 10,000"),
            ("bc_epochs", 1 <= self.bc_epochs <= 10_000, "1 to 10,000"),
            ("bc_lr", self.bc_lr > 0, "positive"),
            ("action_head", self.action_head in ACTION_HEADS, f"one of {', '.join(ACTION_HEADS)}"),
            ("prior", self.prior in PRIORS, f"one of {', '.join(PRIORS)}"),
            ("prior", self.prior != "suggest" or bool(self.suggest),
             'sptf or none unless a dispatcher is named in suggest (prior suggest anchors to it: set suggest, '
             'e.g. suggest = "lp_dispatch")'),
            ("prior_beta", 0 < self.prior_beta <= MAX_PRIOR_WEIGHT, f"positive and at most {MAX_PRIOR_WEIGHT:g}"),
            ("prior_l2", 0 <= self.prior_l2 <= MAX_PRIOR_WEIGHT, f"0 to {MAX_PRIOR_WEIGHT:g}"),
            ("prior_margin", 0 <= self.prior_margin <= MAX_PRIOR_WEIGHT, f"0 (off) to {MAX_PRIOR_WEIGHT:g}"),
            ("prior_margin_steps", 1 <= self.prior_margin_steps <= MAX_STEPS, f"1 to {MAX_STEPS:,} env steps"),
            ("prior_teacher", not self.prior_teacher or (self.prior != "none" and self.prior_margin > 0),
             'empty, or used with prior = "sptf" and prior_margin above 0 (the teacher\'s labels enter through '
             "the prior's margin loss; the paper recipe turns the prior off)"),
            ("prior_teacher_fraction", 0 < self.prior_teacher_fraction <= 1, "above 0 and at most 1"),
            ("prior_gate", 0 <= self.prior_gate <= MAX_PRIOR_WEIGHT and (self.prior_gate == 0 or self.prior != "none"),
             f"0 (off) to {MAX_PRIOR_WEIGHT:g} Q units, and above 0 only with a prior"),
            ("prior_candidates", len(self.prior_candidates) <= MAX_PRIOR_CANDIDATES
             and all(isinstance(n, str) and 0 < len(n) <= 64 for n in self.prior_candidates)
             and len(set(self.prior_candidates)) == len(self.prior_candidates),
             f"at most {MAX_PRIOR_CANDIDATES} distinct dispatcher names"),
            ("gate_candidates", len(self.gate_candidates) <= MAX_GATE_CANDIDATES
             and all(0 <= g <= MAX_PRIOR_WEIGHT for g in self.gate_candidates),
             f"at most {MAX_GATE_CANDIDATES} gates, each 0 to {MAX_PRIOR_WEIGHT:g} Q units"),
            ("eval_every", 1 <= self.eval_every <= MAX_STEPS, f"1 to {MAX_STEPS:,}"),
            ("eval_hours", 0 < self.eval_hours <= 24 * 7, "positive and at most a week (hours)"),
            ("eval_seeds", 1 <= len(self.eval_seeds) <= 1000 and all(0 <= s <= MAX_SEED for s in self.eval_seeds),
             f"a non-empty list of at most 1,000 seeds in 0..{MAX_SEED}"),
            ("eval_test_sets", len(self.eval_test_sets) <= N_TEST_SETS
             and all(1 <= t <= N_TEST_SETS for t in self.eval_test_sets),
             f"at most {N_TEST_SETS} test sets in 1..{N_TEST_SETS}"),
            ("hypernet_embed", 1 <= self.hypernet_embed <= MAX_WIDTH, f"1 to {MAX_WIDTH:,}"),
            ("sensing_radius_cells", self.sensing_radius_cells > 0, "positive (inf for full observation)"),
            ("time_unit_s", math.isfinite(self.time_unit_s), "finite"),
            ("device", self.device in ("auto", "cpu", "cuda"), "auto, cpu or cuda"),
            ("threads", 1 <= self.threads <= 1024, "1 to 1,024"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise ConfigError(f"{name}: must be {want}, got {getattr(self, name)!r}")

    @property
    def burn_in_steps(self) -> int:
        """The burn-in the updates sample: ``burn_in`` with the GRU agent, 0 with the feed-forward one (whose Q
        at a step does not depend on the steps before it)."""
        return self.burn_in if self.agent == "gru" else 0

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists), for checkpoints and config.toml."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def env_config(self, **overrides: Any) -> EnvConfig:
        """The env settings this run trains with: the ``learner`` env preset with this config's shift length,
        decision window, step cap (0: ``"auto"``), sensing radius, ``wait_action``, reward weights and the
        heuristic costs of ``prior`` (``prior_features``), then
        any ``EnvConfig`` field given by keyword (e.g. ``hours=cfg.eval_hours, episode_limit=None``).

        Raises:
            ConfigError: an unknown env setting.
        """
        from pitfleet.env.config import AUTO, EnvConfig

        return EnvConfig.preset("learner", **{
            "hours": self.hours, "decision_window_s": self.decision_window_s,
            "episode_limit": self.episode_limit or AUTO, "sensing_radius_cells": self.sensing_radius_cells,
            "wait_action": self.wait_action, "reward_per_ton": self.reward_per_ton,
            "penalty_per_wait_min": self.penalty_per_wait_min, "penalty_per_litre": self.penalty_per_litre,
            "prior_features": "sptf" if self.prior == "sptf" else "none", **overrides})


LEGACY_DEFAULTS: dict[str, Any] = {"site_head": False, "mixer_attention": False, "wait_action": True,
                                   "td_lambda": 0.0, "window": 0, "burn_in": 0, "penalty_per_wait_min": 0.0,
                                   "prior": "none", "prior_beta": 1.0, "prior_margin": 0.0, "agent": "gru",
                                   "eval_seeds": (0, 1), "eval_test_sets": tuple(range(7, 13)),
                                   "gate_candidates": (), "prior_candidates": (),
                                   "action_head": "per_action"}
"""what a saved config that lacks a field meant: the behaviour before the field existed"""

RECIPES: dict[str, dict[str, Any]] = {
    "pitfleet": {},
    "paper": {"prior": "none", "prior_margin": 0.0, "eps_start": 1.0, "eps_anneal_steps": 50_000,
              "action_head": "per_action"},
}
"""named starting points of a config: ``pitfleet`` is the defaults (QMIX / GMM-QMIX on a residual ``sptf``
prior with a margin loss, docs/results/learning.md); ``paper`` the plain networks the paper describes"""


def recipe_config(name: str) -> LearnConfig:
    """The config a recipe of ``RECIPES`` names (the defaults with its settings).

    Raises:
        ConfigError: an unknown recipe name.
    """
    if name not in RECIPES:
        raise ConfigError(f"recipe: unknown recipe {name!r}; use one of {', '.join(RECIPES)}")
    return config_from_dict(RECIPES[name], source=f"recipe {name}")


def saved_config(values: dict[str, Any], source: str = "checkpoint") -> LearnConfig:
    """The config of a checkpoint or run folder: fields it lacks take the value they had before they existed."""
    return config_from_dict({**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in values}, **values},
                            source=source)


def config_from_dict(values: dict[str, Any], base: LearnConfig | None = None, source: str = "config") -> LearnConfig:
    """``base`` with fields overridden from a dict; unknown keys and wrong types are one-line errors."""
    base = base or LearnConfig()
    known = {f.name: f for f in fields(LearnConfig)}
    merged = asdict(base)
    for key, value in values.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6) or [k for k in known
                                                                                if k.startswith(key[:3])]
            hint = f"; did you mean {close[0]}?" if close else f"; known keys: {', '.join(sorted(known))}"
            raise ConfigError(f"{source}: unknown key {key!r}{hint}")
        default = merged[key]
        if str(known[key].type).startswith("tuple[str"):
            if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{source}: {key} must be a list of names, got {value!r}")
            value = tuple(value)
        elif str(known[key].type).startswith("tuple[float"):
            if not isinstance(value, list | tuple) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{source}: {key} must be a list of numbers, got {value!r}")
            value = tuple(float(v) for v in value)
        elif isinstance(default, tuple):
            if not isinstance(value, list | tuple) or not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{source}: {key} must be a list of whole numbers, got {value!r}")
            value = tuple(value)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{source}: {key} must be true or false, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
            value = float(value)
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{source}: {key} must be a whole number, got {value!r}")
        elif isinstance(default, str) and not isinstance(value, str):
            raise ConfigError(f"{source}: {key} must be a string, got {value!r}")
        merged[key] = value
    return LearnConfig(**merged)


MAX_CONFIG_BYTES = 1024 * 1024
"""the largest --config TOML file, bytes (a config of every field is under 4 kB)"""


def load_config(path: str | Path, base: LearnConfig | None = None, saved: bool = False) -> LearnConfig:
    """A LearnConfig from a TOML file (any subset of the fields).

    Args:
        path: the TOML file.
        base: the config the file's fields override (default: the defaults).
        saved: the file is a run's own ``config.toml``: fields it lacks mean what they did before they
            existed (``LEGACY_DEFAULTS``), not today's defaults.
    """
    from pitfleet.mine.files import FileRefusedError, read_bounded_text

    path = Path(path)
    try:
        values = tomllib.loads(read_bounded_text(path, MAX_CONFIG_BYTES))
    except FileNotFoundError:
        raise ConfigError(f"config: {path} does not exist; give the path of a TOML file") from None
    except FileRefusedError as err:
        raise ConfigError(f"config: {path} {err.problem}; give the path of a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config: {path} is not UTF-8 text; save it as UTF-8 TOML") from None
    except IsADirectoryError:
        raise ConfigError(f"config: {path} is a folder; give a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config: {path} is not valid TOML ({err}); fix the file") from None
    except OSError as err:
        raise ConfigError(f"config: {path} cannot be read ({err.strerror or err}); give a readable TOML file") from None
    if saved:
        values = {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in values}, **values}
    return config_from_dict(values, base, source=str(path))


def dumps_config(config: LearnConfig) -> str:
    """TOML text of every field (for runs/<name>/config.toml)."""
    lines = []
    for key, value in config.to_dict().items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            text = f'"{value}"'
        elif isinstance(value, list):
            text = "[" + ", ".join(f'"{v}"' if isinstance(v, str) else str(v) for v in value) + "]"
        else:
            text = repr(value)
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"

"""What a trained GMM-QMIX mixture learnt: components, their haul-cycle phase, agreement with the simulator.

Each component is labelled with the haul-cycle phase the paper names (return empty, loaded transit,
loading/unloading dwell) that it is nearest to in the data: the phase of most of the truck observations it
is the most probable component for, over one shift the policy dispatches. The labels are then checked
against the simulator's own truck states on a second shift (another seed): agreement is the share of its
truck observations whose most probable component carries the truck's true phase; chance is always
answering that shift's most frequent phase.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pitfleet.learn.gmm import GMMEncoder, GMMParams
from pitfleet.learn.policy import LearnedPolicy
from pitfleet.sim.state import TruckState

PHASES = ("return empty", "loaded transit", "dwell")
_PHASE_OF = {TruckState.TRAVEL_EMPTY: 0, TruckState.TRAVEL_LOADED: 1, TruckState.QUEUE_LOAD: 2,
             TruckState.SPOT: 2, TruckState.LOAD: 2, TruckState.QUEUE_DUMP: 2, TruckState.DUMP: 2}
"""idle, fuelling and broken trucks belong to no phase and are left out of the agreement"""


@dataclass
class GMMReport:
    """A mixture and how its components line up with the haul cycle."""

    features: list[str]
    params: GMMParams
    labels: list[str]
    """phase label of every component"""
    agreement: float
    """share of phased truck observations whose most probable component has the true phase's label"""
    chance: float
    """agreement of always answering the most frequent phase"""
    phase_share: dict[str, float]
    points: np.ndarray
    """(N, D) GMM features of the phased observations"""
    truth: np.ndarray
    """(N,) phase index of each point"""
    components: np.ndarray
    """(N,) most probable component of each point"""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no points)."""
        return {"features": self.features, "k": self.params.k, "labels": self.labels,
                "weights": [round(float(w), 4) for w in self.params.weights],
                "means": [[round(float(v), 4) for v in row] for row in self.params.means],
                "agreement": round(self.agreement, 4), "chance": round(self.chance, 4),
                "phase_share": {k: round(v, 4) for k, v in self.phase_share.items()}, "points": len(self.truth)}


def encoder_of(policy: LearnedPolicy) -> GMMEncoder:
    """The GMM encoder of a qmix_gmm policy.

    Raises:
        ValueError: the policy has none.
    """
    encoder = policy.agent.encoder
    if not isinstance(encoder, GMMEncoder):
        raise ValueError(f"{policy.source} is a {policy.cfg.algo} policy, not qmix_gmm")
    return encoder


def collect(policy: LearnedPolicy, env: Any, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Run one greedy shift; return the GMM features of every truck observation and its true phase (-1: none)."""
    index = encoder_of(policy).features.numpy()
    env.reset(seed)
    policy.reset(env.n_agents)
    xs, phases = [], []
    while True:
        obs = env.get_obs_array()
        xs.append(obs[:, index])
        view = env.view
        phases.append([_PHASE_OF.get(view.truck(i).state, -1) for i in range(view.n_trucks)])
        _, terminated, truncated, _ = env.step(policy.act(obs, env.get_avail_actions()))
        if terminated or truncated:
            break
    return np.concatenate(xs).astype(np.float64), np.concatenate([np.array(p) for p in phases])


def build_report(policy: LearnedPolicy, params: GMMParams, x_label: np.ndarray, phase_label: np.ndarray,
                 x: np.ndarray, phase: np.ndarray) -> GMMReport:
    """Label the components on one shift's observations, measure agreement on another's.

    Args:
        policy: a qmix_gmm policy (its encoder computes the posteriors).
        params: the mixture (weights, means for the table and the plot).
        x_label, phase_label: GMM features and true phases (-1: none) of the labelling shift.
        x, phase: the same of the shift the agreement is measured on.
    """
    encoder = encoder_of(policy)
    names = [policy.obs_features[int(i)] for i in encoder.features] if policy.obs_features else []

    def most_probable(points: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return encoder.posterior(torch.as_tensor(points, dtype=torch.float32)).numpy().argmax(axis=1)

    keep, keep_label = phase >= 0, phase_label >= 0
    x, phase = x[keep], phase[keep]
    if not len(x) or not keep_label.any():
        raise ValueError("the shift had no truck in a haul-cycle phase")
    votes = np.zeros((params.k, len(PHASES)))
    np.add.at(votes, (most_probable(x_label[keep_label]), phase_label[keep_label]), 1.0)
    # a component no observation picked takes the phase whose mean lies nearest to its mean
    centres = np.stack([x_label[phase_label == p].mean(axis=0) if (phase_label == p).any()
                        else np.full(x_label.shape[1], np.inf) for p in range(len(PHASES))])
    nearest = ((params.means[:, None, :] - centres[None, :, :]) ** 2).sum(-1).argmin(axis=1)
    label_index = np.where(votes.sum(axis=1) > 0, votes.argmax(axis=1), nearest)
    labels = [PHASES[int(j)] for j in label_index]
    component = most_probable(x)
    agreement = float((label_index[component] == phase).mean())
    counts = np.bincount(phase, minlength=len(PHASES))
    share = {PHASES[p]: float(counts[p] / counts.sum()) for p in range(len(PHASES))}
    return GMMReport(features=names, params=params, labels=labels, agreement=agreement,
                     chance=float(counts.max() / counts.sum()), phase_share=share, points=x, truth=phase,
                     components=component)


def plot_report(report: GMMReport, path: str | Path, axes: tuple[int, int] | None = None) -> tuple[str, str]:
    """Components projected on two features (2-sigma covariance ellipses), points coloured by true phase.

    Args:
        report: the report to draw.
        path: PNG to write.
        axes: feature indices to project on; default the two non-binary features along which the component
            means differ most relative to the points' spread (binary and one-hot features make a poor picture).

    Returns:
        The two feature names used.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    params = report.params
    if axes is None:
        pts = report.points
        varied = [f for f in range(params.d) if len(np.unique(pts[:, f].round(3))) > 2] or list(range(params.d))
        score = {f: params.means[:, f].std() / (pts[:, f].std() + 1e-9) for f in varied}
        order = sorted(varied, key=lambda f: -score[f])
        axes = (order[0], order[1] if len(order) > 1 else order[0])
    i, j = axes
    full = _full_covariances(params)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    rng = np.random.default_rng(0)
    show = rng.choice(len(report.points), size=min(3000, len(report.points)), replace=False)
    jitter = rng.normal(scale=0.01, size=(len(show), 2))  # one-hot and binary features pile up otherwise
    colours = ("tab:blue", "tab:orange", "tab:green")
    for p, name in enumerate(PHASES):
        sel = show[report.truth[show] == p]
        if len(sel):
            ax.scatter(report.points[sel, i] + jitter[: len(sel), 0], report.points[sel, j] + jitter[: len(sel), 1],
                       s=4, alpha=0.35, color=colours[p], label=f"truck state: {name}")
    for k in range(params.k):
        cov = full[k][np.ix_([i, j], [i, j])]
        values, vectors = np.linalg.eigh(cov)
        angle = float(np.degrees(np.arctan2(vectors[1, -1], vectors[0, -1])))
        width, height = 4 * np.sqrt(np.maximum(values[::-1], 1e-12))
        ax.add_patch(Ellipse((params.means[k, i], params.means[k, j]), width, height, angle=angle, fill=False,
                             lw=2, color="black"))
        ax.annotate(f"{k}: {report.labels[k]} (w {params.weights[k]:.2f})", (params.means[k, i], params.means[k, j]),
                    xytext=(0, 8 + 12 * k), textcoords="offset points", fontsize=8, ha="center", va="bottom",
                    bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8})
    names = (report.features[i] if report.features else f"feature {i}",
             report.features[j] if report.features else f"feature {j}")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(f"GMM components (K={params.k}); label agreement {100 * report.agreement:.1f}% "
                 f"(chance {100 * report.chance:.1f}%)")
    ax.legend(loc="best", fontsize=8, markerscale=3)
    from pitfleet.learn.plot import save_figure

    save_figure(fig, Path(path))
    return names


def _full_covariances(params: GMMParams) -> np.ndarray:
    k, d = params.k, params.d
    c = params.covariances
    if params.covariance_type == "full":
        return c
    if params.covariance_type == "tied":
        return np.broadcast_to(c, (k, d, d))
    if params.covariance_type == "diag":
        return c[:, :, None] * np.eye(d)
    return c[:, None, None] * np.eye(d)

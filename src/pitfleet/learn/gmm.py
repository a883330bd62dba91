"""Gaussian-mixture state encoder of GMM-QMIX: EM fits (scikit-learn) and a batched torch posterior.

A truck's observation ``x`` (D features) is turned into the posterior probabilities ``p(k | x)`` over K latent
modes of a Gaussian mixture fitted with EM; an MLP then embeds them. The mixture is refitted from time to time
on fresh observations, so :func:`fit_gmm` warm-starts from the previous fit and re-orders the new components
so that component ``j`` keeps its meaning (the network downstream has learned what input ``j`` stands for).

Covariances and their Cholesky factors follow scikit-learn's conventions for each ``covariance_type``:

=============  ======================  ==================================================
type           ``covariances``         ``precisions_cholesky``
=============  ======================  ==================================================
``full``       ``(K, D, D)``           ``(K, D, D)`` upper triangular, precision = L @ L.T
``tied``       ``(D, D)``              ``(D, D)`` upper triangular, shared by all components
``diag``       ``(K, D)``              ``(K, D)``, 1 / sqrt of the variances
``spherical``  ``(K,)``                ``(K,)``, 1 / sqrt of the variance
=============  ======================  ==================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from scipy.optimize import linear_sum_assignment
from sklearn.mixture import GaussianMixture
from torch import nn
from torch.nn import functional as F

from pitfleet.errors import ConfigError

COVARIANCE_TYPES = ("full", "diag", "tied", "spherical")

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GMMSettings:
    """How the mixture is fitted.

    Attributes:
        k: number of mixture components (latent modes).
        covariance_type: ``full``, ``diag``, ``tied`` or ``spherical`` (scikit-learn's meaning).
        reg_covar: added to the diagonal of each covariance, so a component sitting on near-constant features
            keeps an invertible covariance.
        max_iter: EM iterations at most.
        seed: seed of the k-means initialisation of a cold fit.
    """

    k: int = 3
    covariance_type: str = "full"
    reg_covar: float = 1e-4
    max_iter: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        # bool is an int subclass; True as a component count is a typo, not a setting.
        if not isinstance(self.k, int) or isinstance(self.k, bool) or self.k < 1:
            raise ConfigError(f"gmm.k: must be a whole number >= 1, got {self.k!r}; give the number of modes")
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ConfigError(f"gmm.covariance_type: must be one of {', '.join(COVARIANCE_TYPES)}, "
                              f"got {self.covariance_type!r}; pick one of those")
        reg = self.reg_covar
        if isinstance(reg, bool) or not isinstance(reg, int | float) or not math.isfinite(reg) or reg < 0:
            raise ConfigError(f"gmm.reg_covar: must be a finite number >= 0, got {reg!r}; try 1e-4")
        if not isinstance(self.max_iter, int) or isinstance(self.max_iter, bool) or self.max_iter < 1:
            raise ConfigError(f"gmm.max_iter: must be a whole number >= 1, got {self.max_iter!r}; try 100")
        # scikit-learn's random_state accepts [0, 2**32 - 1] only.
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed < 2**32:
            raise ConfigError(f"gmm.seed: must be a whole number in [0, 2**32), got {self.seed!r}")


def _cov_shape(covariance_type: str, k: int, d: int) -> tuple[int, ...]:
    """Shape of ``covariances`` and of ``precisions_cholesky`` for a covariance type."""
    return {"full": (k, d, d), "tied": (d, d), "diag": (k, d), "spherical": (k,)}[covariance_type]


@dataclass(frozen=True, eq=False)
class GMMParams:
    """A fitted mixture, as float64 arrays in scikit-learn's conventions (see the module docstring).

    Attributes:
        weights: ``(K,)`` mixing weights, summing to one.
        means: ``(K, D)`` component means.
        covariance_type: ``full``, ``diag``, ``tied`` or ``spherical``.
        precisions_cholesky: Cholesky factors of the precisions, shaped by ``covariance_type``.
        covariances: covariances, shaped by ``covariance_type``.

    Raises:
        ValueError: an array has the wrong shape or holds non-finite values, or the covariance type is unknown.
    """

    weights: FloatArray
    means: FloatArray
    covariance_type: str
    precisions_cholesky: FloatArray
    covariances: FloatArray

    def __post_init__(self) -> None:
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ValueError(f"gmm params: covariance_type must be one of {', '.join(COVARIANCE_TYPES)}, "
                             f"got {self.covariance_type!r}")
        for name in ("weights", "means", "precisions_cholesky", "covariances"):
            # Copies, so the caller's arrays (or scikit-learn's attributes) never alias a stored fit.
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=np.float64))
        if self.means.ndim != 2 or self.means.shape[0] < 1 or self.means.shape[1] < 1:
            raise ValueError(f"gmm params: means must have shape (K, D) with K, D >= 1, got {self.means.shape}")
        k, d = self.means.shape
        want = {"weights": (k,), "precisions_cholesky": _cov_shape(self.covariance_type, k, d),
                "covariances": _cov_shape(self.covariance_type, k, d)}
        for name, shape in want.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"gmm params: {name} must have shape {shape} for K={k}, D={d}, "
                                 f"covariance_type={self.covariance_type!r}, got {got}")
        for name in ("weights", "means", "precisions_cholesky", "covariances"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"gmm params: {name} holds non-finite values")
        if np.any(self.weights < 0):
            raise ValueError(f"gmm params: weights must be >= 0, got {self.weights.tolist()}")

    @property
    def k(self) -> int:
        """Number of components."""
        return int(self.means.shape[0])

    @property
    def d(self) -> int:
        """Number of features."""
        return int(self.means.shape[1])

    def full_precisions_cholesky(self) -> FloatArray:
        """The precision Cholesky factors expanded to ``(K, D, D)`` upper-triangular matrices.

        Returns:
            ``L`` with ``precision_k = L[k] @ L[k].T``, the ``full`` convention whatever ``covariance_type`` is.
        """
        k, d = self.k, self.d
        pc = self.precisions_cholesky
        if self.covariance_type == "full":
            return pc.copy()
        if self.covariance_type == "tied":
            return np.broadcast_to(pc, (k, d, d)).copy()
        if self.covariance_type == "diag":
            return pc[:, :, None] * np.eye(d)
        return pc[:, None, None] * np.eye(d)

    def precisions(self) -> FloatArray:
        """Precision matrices in the shape scikit-learn's ``precisions_init`` wants for ``covariance_type``."""
        pc = self.precisions_cholesky
        if self.covariance_type == "full":
            prec = pc @ np.swapaxes(pc, -1, -2)
        elif self.covariance_type == "tied":
            prec = pc @ pc.T
        else:
            return pc**2
        # scikit-learn checks symmetry; L @ L.T can miss it by rounding.
        return 0.5 * (prec + np.swapaxes(prec, -1, -2))

    def permute(self, order: npt.ArrayLike) -> GMMParams:
        """The same mixture with its components re-ordered: new component ``j`` is old component ``order[j]``.

        Args:
            order: a permutation of ``range(K)``.

        Returns:
            A new :class:`GMMParams`; a ``tied`` covariance is shared, so only weights and means move.

        Raises:
            ValueError: ``order`` is not a permutation of ``range(K)``.
        """
        idx = np.asarray(order)
        if idx.shape != (self.k,) or not np.array_equal(np.sort(idx), np.arange(self.k)):
            raise ValueError(f"gmm permute: order must be a permutation of range({self.k}), got {idx.tolist()}")
        tied = self.covariance_type == "tied"
        return GMMParams(
            weights=self.weights[idx], means=self.means[idx], covariance_type=self.covariance_type,
            precisions_cholesky=self.precisions_cholesky if tied else self.precisions_cholesky[idx],
            covariances=self.covariances if tied else self.covariances[idx],
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values (str and nested lists of float) for checkpoints and JSON."""
        return {"covariance_type": self.covariance_type, "weights": self.weights.tolist(),
                "means": self.means.tolist(), "precisions_cholesky": self.precisions_cholesky.tolist(),
                "covariances": self.covariances.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GMMParams:
        """Rebuild a mixture written by :meth:`to_dict` (lists or arrays).

        Args:
            data: mapping with keys ``covariance_type``, ``weights``, ``means``, ``precisions_cholesky`` and
                ``covariances``.

        Returns:
            The mixture.

        Raises:
            ValueError: a key is missing, a value is not numeric, or a shape does not fit ``means``.
        """
        keys = ("covariance_type", "weights", "means", "precisions_cholesky", "covariances")
        missing = [key for key in keys if key not in data]
        if missing:
            raise ValueError(f"gmm params: missing {', '.join(missing)} (expected keys {', '.join(keys)})")
        arrays: dict[str, FloatArray] = {}
        for key in keys[1:]:
            try:
                arrays[key] = np.asarray(data[key], dtype=np.float64)
            except (TypeError, ValueError) as exc:  # ragged lists or strings
                raise ValueError(f"gmm params: {key} is not a numeric array ({exc})") from None
        return cls(covariance_type=str(data["covariance_type"]), **arrays)

    def to_sklearn(self) -> GaussianMixture:
        """A fitted-looking ``GaussianMixture`` holding these parameters (for reference computations)."""
        gm = GaussianMixture(n_components=self.k, covariance_type=self.covariance_type)
        gm.weights_ = self.weights.copy()
        gm.means_ = self.means.copy()
        gm.covariances_ = self.covariances.copy()
        gm.precisions_cholesky_ = self.precisions_cholesky.copy()
        pc = self.precisions_cholesky
        gm.precisions_ = pc @ np.swapaxes(pc, -1, -2) if self.covariance_type in ("full", "tied") else pc**2
        gm.converged_ = True
        gm.n_iter_ = 0
        gm.lower_bound_ = -np.inf
        gm.n_features_in_ = self.d
        return gm

    def predict_proba(self, x: npt.ArrayLike) -> FloatArray:
        """Posterior probabilities ``(N, K)`` computed by scikit-learn: the reference for :class:`GMMPosterior`.

        Args:
            x: ``(N, D)`` observations.
        """
        return np.asarray(self.to_sklearn().predict_proba(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def match_components(old_means: npt.ArrayLike, new_means: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """The order of new components that best lines them up with the old ones (Hungarian assignment).

    Minimises the summed squared distance between ``old_means[j]`` and ``new_means[order[j]]``, so that
    ``new_params.permute(order)`` keeps component ``j`` where the old fit had it.

    Args:
        old_means: ``(K, D)`` means of the previous fit.
        new_means: ``(K, D)`` means of the new fit.

    Returns:
        ``order``, a permutation of ``range(K)``.

    Raises:
        ValueError: the two arrays are not both ``(K, D)`` of the same shape.
    """
    old = np.asarray(old_means, dtype=np.float64)
    new = np.asarray(new_means, dtype=np.float64)
    if old.ndim != 2 or old.shape != new.shape:
        raise ValueError(f"gmm match: means must both be (K, D) of one shape, got {old.shape} and {new.shape}")
    cost = np.sum((old[:, None, :] - new[None, :, :]) ** 2, axis=-1)
    rows, cols = linear_sum_assignment(cost)
    # rows come back as arange(K), so cols[j] is the new component assigned to old component j.
    order = np.empty(old.shape[0], dtype=np.intp)
    order[rows] = cols
    return order


def fit_gmm(x: npt.ArrayLike, settings: GMMSettings, previous: GMMParams | None = None) -> GMMParams:
    """Fit a Gaussian mixture to observations with EM.

    Args:
        x: ``(N, D)`` observations, ``N >= K``, all finite.
        settings: number of components, covariance type, regularisation, iteration cap, seed.
        previous: an earlier fit with the same K, D and covariance type. EM then starts from it instead of
            k-means, and the new components are re-ordered (:func:`match_components`) so component ``j`` keeps
            its meaning for the network that reads the posteriors.

    Returns:
        The fitted mixture.

    Raises:
        ConfigError: ``x`` is not 2-D, has fewer than K rows or holds non-finite values, or ``previous`` does
            not fit ``settings`` and ``x``.
    """
    data = np.asarray(x, dtype=np.float64)
    k = settings.k
    if data.ndim != 2:
        raise ConfigError(f"gmm: observations must be a 2-D (N, D) array, got shape {data.shape}; "
                          "stack one row per observation")
    if data.shape[0] < k or not np.all(np.isfinite(data)):
        bad = int(np.sum(~np.all(np.isfinite(data), axis=1)))
        raise ConfigError(f"gmm: need at least K={k} finite observations (rows), got {data.shape[0]} rows of which "
                          f"{bad} hold NaN or inf; collect more steps, drop bad rows or lower gmm.k")
    init: dict[str, Any] = {}
    if previous is not None:
        if (previous.k, previous.d, previous.covariance_type) != (k, data.shape[1], settings.covariance_type):
            raise ConfigError(
                f"gmm: previous fit has K={previous.k}, D={previous.d}, covariance_type="
                f"{previous.covariance_type!r} but the refit has K={k}, D={data.shape[1]}, covariance_type="
                f"{settings.covariance_type!r}; refit without previous")
        # Weights must sum to one within scikit-learn's tolerance; re-normalise what a checkpoint rounded.
        init = {"weights_init": previous.weights / previous.weights.sum(), "means_init": previous.means,
                "precisions_init": previous.precisions()}
    gm = GaussianMixture(n_components=k, covariance_type=settings.covariance_type, reg_covar=settings.reg_covar,
                         max_iter=settings.max_iter, random_state=settings.seed, **init)
    gm.fit(data)
    fitted = GMMParams(weights=gm.weights_, means=gm.means_, covariance_type=settings.covariance_type,
                       precisions_cholesky=gm.precisions_cholesky_, covariances=gm.covariances_)
    if previous is None:
        return fitted
    # A warm start usually keeps the order, but EM can still swap two nearby components; match to be sure.
    return fitted.permute(match_components(previous.means, fitted.means))


class GMMPosterior(nn.Module):
    """Posterior probabilities ``p(k | x)`` of a fitted mixture, batched over any leading dimensions.

    Every covariance type is held as full upper-triangular precision factors ``L`` (``precision = L @ L.T``),
    so one matrix product serves them all: ``y_k = x @ L_k - mu_k @ L_k`` for all K at once, and
    ``log N(x | mu_k, Sigma_k) = -0.5 * |y_k|^2 + sum(log diag L_k) - 0.5 * D * log(2 pi)``.

    The buffers follow the module's dtype and device (``.double()``, ``.to(device)``). They are computed in
    float64 and then rounded once to the module's dtype; a module cast from float32 to float64 keeps the
    float32-rounded values until :meth:`load_params` is called again.

    Args:
        params: the fitted mixture.
        dtype: dtype of the buffers; the torch default dtype when None.
    """

    means: torch.Tensor
    log_weights: torch.Tensor
    precisions_cholesky: torch.Tensor
    factor: torch.Tensor
    mean_proj: torch.Tensor
    log_norm: torch.Tensor

    def __init__(self, params: GMMParams, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.k = params.k
        self.d = params.d
        dtype = dtype or torch.get_default_dtype()
        k, d = self.k, self.d
        self.register_buffer("means", torch.zeros(k, d, dtype=dtype))
        self.register_buffer("log_weights", torch.zeros(k, dtype=dtype))
        self.register_buffer("precisions_cholesky", torch.zeros(k, d, d, dtype=dtype))
        # Derived buffers, kept so forward is one matmul and a few element-wise ops.
        self.register_buffer("factor", torch.zeros(d, k * d, dtype=dtype))  # factor[:, k*D:(k+1)*D] = L_k
        self.register_buffer("mean_proj", torch.zeros(k, d, dtype=dtype))  # mu_k @ L_k
        self.register_buffer("log_norm", torch.zeros(k, dtype=dtype))  # log w_k + log det L_k - D/2 log 2 pi
        self.load_params(params)

    @torch.no_grad()
    def load_params(self, params: GMMParams) -> None:
        """Refresh the buffers in place from a refit, so the network around this module is not rebuilt.

        Args:
            params: a mixture with the same K and D (the covariance type may differ).

        Raises:
            ValueError: K or D differs from the mixture the module was built with.
        """
        if (params.k, params.d) != (self.k, self.d):
            raise ValueError(f"gmm posterior: built for K={self.k}, D={self.d}, got params with K={params.k}, "
                             f"D={params.d}; build a new GMMPosterior")
        chol = params.full_precisions_cholesky()
        with np.errstate(divide="ignore"):  # a zero weight is a component that never wins: log 0 = -inf
            log_w = np.log(params.weights)
        log_det = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
        values = {
            "means": params.means,
            "log_weights": log_w,
            "precisions_cholesky": chol,
            "factor": np.transpose(chol, (1, 0, 2)).reshape(self.d, self.k * self.d),
            "mean_proj": np.einsum("kd,kde->ke", params.means, chol),
            "log_norm": log_w + log_det - 0.5 * self.d * math.log(2.0 * math.pi),
        }
        for name, value in values.items():
            getattr(self, name).copy_(torch.from_numpy(np.ascontiguousarray(value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Posterior probabilities of the components.

        Args:
            x: ``(..., D)`` observations, in the module's dtype and on its device.

        Returns:
            ``(..., K)`` probabilities summing to one over the last dimension.
        """
        if x.shape[-1] != self.d:
            raise ValueError(f"gmm posterior: expected {self.d} features in the last dimension, got {x.shape}")
        y = torch.matmul(x, self.factor).unflatten(-1, (self.k, self.d)) - self.mean_proj
        log_joint = self.log_norm - 0.5 * y.square().sum(-1)
        # softmax is exp(log_joint - logsumexp(log_joint)), max-shifted like logsumexp, in one fused kernel
        # instead of three: about a third faster at 8 x 10 trucks.
        return torch.softmax(log_joint, dim=-1)


# --- the encoder in front of the agent network -----------------------------------------------------------
ENCODER_MODES = ("posterior", "posterior+raw")
# The quantities the paper's GMM sees: load status, speed, fuel, terrain under the truck, distance (here:
# travel time) to the next site and the queue at the target. Our observation has the truck type's top speed,
# not its current speed (a truck's speed follows from terrain, grade and load, which are there).
DEFAULT_FEATURES = ("loaded", "max_speed", "fuel", "terrain_road", "terrain_normal", "terrain_hill", "terrain_mud",
                    "target_travel_time", "target_queue")


def unfitted_params(k: int, d: int, covariance_type: str = "full") -> GMMParams:
    """K identical unit components: every posterior is exactly 1/K until the first fit."""
    shapes = {"full": np.broadcast_to(np.eye(d), (k, d, d)), "tied": np.eye(d), "diag": np.ones((k, d)),
              "spherical": np.ones(k)}
    eye = shapes[covariance_type]
    return GMMParams(weights=np.full(k, 1.0 / k), means=np.zeros((k, d)), covariance_type=covariance_type,
                     precisions_cholesky=eye, covariances=eye)


class GMMEncoder(nn.Module):
    """Observation -> GMM posteriors over K modes -> MLP embedding, in front of the agent network's layers.

    The input is the agent network's whole input vector (observation first, then last action and agent id
    one-hots); the observation part is replaced by the embedding (``posterior``: the paper's encoder) or
    kept beside it (``posterior+raw``); what follows the observation is passed through.

    Args:
        input_size: length of the agent input vector.
        obs_size: length of its observation part.
        features: observation indices the GMM sees.
        k: mixture components.
        embed: embedding width.
        mode: ``posterior`` or ``posterior+raw``.
        covariance_type: covariance type of the mixture (fixes the buffers' layout until the first fit).
    """

    features: torch.Tensor
    fitted: torch.Tensor
    obs_factor: torch.Tensor
    mean_proj: torch.Tensor
    block_sum: torch.Tensor
    log_norm: torch.Tensor

    def __init__(self, input_size: int, obs_size: int, features: list[int], k: int, embed: int,
                 mode: str = "posterior", covariance_type: str = "full") -> None:
        super().__init__()
        if mode not in ENCODER_MODES:
            raise ConfigError(f"gmm_encoder: must be one of {', '.join(ENCODER_MODES)}, got {mode!r}")
        if not features:
            raise ConfigError("gmm_features: the GMM needs at least one observation feature")
        self.input_size, self.obs_size, self.mode, self.k = input_size, obs_size, mode, k
        self.register_buffer("features", torch.tensor(features, dtype=torch.long))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.long))  # number of fits so far
        self.posterior = GMMPosterior(unfitted_params(k, len(features), covariance_type))
        d = len(features)
        # The posterior fused for speed: the feature selection is folded into the precision factors (one
        # matmul straight from the observation) and the per-component sums of squares into a second matmul,
        # so a fleet decision costs a handful of kernels, not a dozen (benchmarks/inference_latency.py).
        self.register_buffer("obs_factor", torch.zeros(obs_size, k * d))
        self.register_buffer("mean_proj", torch.zeros(k * d))
        self.register_buffer("block_sum", -0.5 * torch.kron(torch.eye(k), torch.ones(d, 1)))
        self.register_buffer("log_norm", torch.zeros(k))
        self._refresh()
        self.embed = nn.Linear(k, embed)
        self.out_size = embed + (obs_size if mode == "posterior+raw" else 0) + (input_size - obs_size)

    @torch.no_grad()
    def _refresh(self) -> None:
        post = self.posterior
        self.obs_factor.zero_()
        self.obs_factor[self.features] = post.factor.to(self.obs_factor.dtype)
        self.mean_proj.copy_(post.mean_proj.reshape(-1))
        self.log_norm.copy_(post.log_norm)

    def posteriors(self, obs: torch.Tensor) -> torch.Tensor:
        """GMM posteriors (..., K) straight from observations (..., obs_size): the fused form of
        ``self.posterior(self.gmm_inputs(obs))``."""
        y = torch.matmul(obs, self.obs_factor) - self.mean_proj
        return torch.softmax(torch.matmul(y * y, self.block_sum) + self.log_norm, dim=-1)

    def gmm_inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """The features the GMM sees, from observations (..., obs_size)."""
        return obs.index_select(-1, self.features)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """(..., input_size) -> (..., out_size)."""
        obs = inputs[..., :self.obs_size]
        parts = [F.relu(self.embed(self.posteriors(obs)))]
        if self.mode == "posterior+raw":
            parts.append(obs)
        parts.append(inputs[..., self.obs_size:])
        return torch.cat(parts, dim=-1)

    def load_params(self, params: GMMParams) -> None:
        """Use a new fit (same K and D) and count it."""
        self.posterior.load_params(params)
        self._refresh()
        self.fitted += 1

    @torch.no_grad()
    def fuse_first_layer(self, layer: nn.Linear) -> Callable[[torch.Tensor], torch.Tensor]:
        """For a deployed policy whose weights no longer change: ``layer(self(inputs))`` in five matrix
        kernels and two element-wise ones, straight from 2-D inputs.

        The GMM factors get zero rows for the inputs it does not see (no slicing), and ``layer`` is split
        into its embedding columns and the rest, so the concatenation is never built: ``W [e; r] + b =
        W_e e + W_r r + b``. Made for the decision loop, where every kernel launch is a measurable share of
        a fleet decision (benchmarks/head_latency.py). Call again after any change of weights or fit.

        Args:
            layer: the agent network's first layer, fed by this encoder's output.

        Returns:
            A function of ``(n, input_size)`` inputs giving the layer's ``(n, out)`` pre-activation.
        """
        weight, bias = layer.weight.detach(), layer.bias.detach()
        n_embed, input_size = self.embed.out_features, self.input_size
        factor = weight.new_zeros(input_size, self.obs_factor.shape[1])
        factor[:self.obs_size] = self.obs_factor
        direct = weight.new_zeros(input_size, weight.shape[0])
        rest = weight[:, n_embed:].t()
        direct[input_size - rest.shape[0]:] = rest  # posterior+raw: the observation columns too
        neg_mean, block_sum, log_norm = -self.mean_proj.clone(), self.block_sum.clone(), self.log_norm.clone()
        w_embed, b_embed = self.embed.weight.detach().t().contiguous(), self.embed.bias.detach().clone()
        w_first = weight[:, :n_embed].t().contiguous()

        def first_layer(inputs: torch.Tensor) -> torch.Tensor:
            y = torch.addmm(neg_mean, inputs, factor)
            posterior = torch.softmax(torch.addmm(log_norm, y * y, block_sum), dim=-1)
            embedding = torch.addmm(b_embed, posterior, w_embed).relu_()
            return torch.addmm(bias, inputs, direct).addmm_(embedding, w_first)

        return first_layer


def feature_indices(names: list[str], wanted: tuple[str, ...]) -> list[int]:
    """Positions of the wanted features among the observation's names.

    Raises:
        ConfigError: a wanted name is not an observation feature (the message lists close ones).
    """
    out = []
    for name in wanted:
        if name not in names:
            close = [n for n in names if n.startswith(name[:4])][:5]
            hint = f"; close ones: {', '.join(close)}" if close else "; see env.obs_feature_names()"
            raise ConfigError(f"gmm_features: {name!r} is not an observation feature{hint}")
        out.append(names.index(name))
    return out


class GMMSchedule:
    """The quasi-online fitting schedule of GMM-QMIX.

    The first fit waits for ``cfg.gmm_fit_after`` truck observations gathered under exploration; after it,
    the mixture is refitted every ``cfg.gmm_refit_every`` env steps on observations of the most recent replay
    episodes, warm-started from the previous fit and matched to it, so component ``j`` keeps its meaning.

    Args:
        cfg: the run's settings (``gmm_*`` fields; a ``LearnConfig``).
        encoders: the ``GMMEncoder`` modules to keep in step (online and target agent networks).
    """

    def __init__(self, cfg: Any, encoders: list[GMMEncoder]) -> None:
        self.cfg = cfg
        self.encoders = encoders
        self.params: GMMParams | None = None
        self.fits = 0
        self.last_fit_step = 0
        self.history: list[dict[str, Any]] = []

    def due(self, steps: int, stored_obs: int) -> bool:
        """Whether a fit is due after ``steps`` env steps with ``stored_obs`` truck observations in replay."""
        if self.params is None:
            return stored_obs >= self.cfg.gmm_fit_after
        every = self.cfg.gmm_refit_every
        return bool(every) and steps - self.last_fit_step >= every

    def samples(self, buffer: Any, rng: np.random.Generator) -> np.ndarray:
        """Up to ``gmm_samples`` truck observations (GMM features only) from the newest replay episodes."""
        features = self.encoders[0].features.cpu().numpy()
        want = self.cfg.gmm_samples
        rows, have = [], 0
        for back in range(buffer.size):
            i = (buffer.next - 1 - back) % buffer.capacity
            steps = int(buffer.lengths[i])
            rows.append(buffer.obs[i, :steps][..., features].reshape(-1, len(features)))
            have += rows[-1].shape[0]
            if have >= want:
                break
        x = np.concatenate(rows) if rows else np.zeros((0, len(features)))
        if x.shape[0] > want:
            x = x[rng.choice(x.shape[0], size=want, replace=False)]
        return x.astype(np.float64)

    def fit(self, steps: int, buffer: Any, rng: np.random.Generator) -> dict[str, Any]:
        """Fit (or refit) on recent replay, load the result into every encoder; returns the history entry."""
        cfg = self.cfg
        x = self.samples(buffer, rng)
        settings = GMMSettings(k=cfg.gmm_k, covariance_type=cfg.gmm_covariance, reg_covar=cfg.gmm_reg,
                               max_iter=cfg.gmm_max_iter, seed=(cfg.seed + self.fits) % 2**32)
        previous = self.params
        params = fit_gmm(x, settings, previous)
        shift = float(np.sqrt(((params.means - previous.means) ** 2).sum(-1)).max()) if previous else float("nan")
        for encoder in self.encoders:
            encoder.load_params(params)
        self.params = params
        self.fits += 1
        self.last_fit_step = steps
        entry = {"step": steps, "fit": self.fits, "samples": int(x.shape[0]),
                 "log_likelihood": float(params.to_sklearn().score(x)), "max_mean_shift": shift,
                 "weights": [round(float(w), 4) for w in params.weights]}
        self.history.append(entry)
        return entry

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps (the encoders' buffers travel with the networks)."""
        return {"params": self.params.to_dict() if self.params is not None else None, "fits": self.fits,
                "last_fit_step": self.last_fit_step, "history": list(self.history)}

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore from ``state_dict``."""
        self.params = GMMParams.from_dict(data["params"]) if data.get("params") is not None else None
        self.fits, self.last_fit_step = int(data["fits"]), int(data["last_fit_step"])
        self.history = list(data.get("history", []))

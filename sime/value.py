"""Intra-demo selection: IQL value estimates turned into per-step weights, and manual masks.

Paper, Method, "Intra-demo selection": the weighted diffusion loss uses
w_t = exp((V_{t+H} − V_t)/β), so that the policy imitates the segments that raise the
value and not the mistakes inside an accidentally successful trajectory. V is learned
with Implicit Q-Learning (Kostrikov et al. 2021) from a sparse success reward.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from sime.episodes import Episode
from sime.selection import Selector


@dataclasses.dataclass
class IQLConfig:
    """IQL settings; the defaults are the authors' released configuration for Can.

    Args:
        expectile: τ of the expectile regression of V against Q.
        discount: γ of the Bellman target.
        target_update: Polyak rate of the target Q networks.
        hidden: hidden layer widths of the Q and V networks.
        iterations: gradient steps.
        batch_size: transitions per step.
        lr: Adam learning rate.
        seed: seed of initialization and batch sampling.
    """

    expectile: float = 0.7
    discount: float = 1.0
    target_update: float = 0.005
    hidden: tuple[int, ...] = (300, 400)
    iterations: int = 2000
    batch_size: int = 256
    lr: float = 3e-4
    seed: int = 0

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        if not 0 < self.expectile < 1:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile!r}")
        if not 0 < self.discount <= 1:
            raise ValueError(f"discount must be in (0, 1], got {self.discount!r}")
        if not 0 < self.target_update <= 1:
            raise ValueError(f"target_update must be in (0, 1], got {self.target_update!r}")
        if self.iterations < 1 or self.batch_size < 1:
            raise ValueError(f"iterations and batch_size must be positive, got {self.iterations}, {self.batch_size}")


def _mlp(inputs: int, hidden: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(inputs, width), nn.ReLU()]
        inputs = width
    return nn.Sequential(*layers, nn.Linear(inputs, 1))


def _transitions(episodes: Sequence[Episode], keys: Sequence[str] | None):
    """(s, a, r, s', done) with the sparse success reward: 1 on the last step of a success."""
    s, a, r, s2, d = [], [], [], [], []
    for ep in episodes:
        obs = ep.obs_array(keys)
        reward = np.zeros(len(ep), np.float32)
        reward[-1] = float(ep.success)
        done = np.zeros(len(ep), np.float32)
        done[-1] = 1.0
        s.append(obs), a.append(ep.actions), r.append(reward), d.append(done)
        s2.append(np.concatenate([obs[1:], obs[-1:]]))
    return [torch.from_numpy(np.concatenate(x)).float() for x in (s, a, r, s2, d)]


class IQLValue(nn.Module):
    """Twin Q(s, a) with target copies and V(s) fitted by expectile regression (IQL)."""

    def __init__(self, obs_dim: int, action_dim: int, config: IQLConfig | None = None, obs_keys: Sequence[str] | None = None):
        super().__init__()
        self.config = config or IQLConfig()
        self.obs_keys = None if obs_keys is None else tuple(obs_keys)
        with torch.random.fork_rng():  # initial weights from config.seed alone, whatever ran before
            torch.manual_seed(self.config.seed)
            self.q1, self.q2 = _mlp(obs_dim + action_dim, self.config.hidden), _mlp(obs_dim + action_dim, self.config.hidden)
            self.v = _mlp(obs_dim, self.config.hidden)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.register_buffer("obs_low", torch.zeros(obs_dim))
        self.register_buffer("obs_scale", torch.ones(obs_dim))

    def _norm(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_low) * self.obs_scale

    def value(self, obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        """V(s) for a batch of flat observations (N, obs_dim)."""
        with torch.no_grad():
            return self.v(self._norm(torch.as_tensor(obs, dtype=torch.float32))).squeeze(-1)

    def fit(self, episodes: Sequence[Episode], progress: bool = True) -> IQLValue:
        if not episodes:
            raise ValueError("IQL needs at least one episode")
        if not any(ep.success for ep in episodes):
            raise ValueError("IQL with a sparse success reward needs at least one successful episode")
        cfg = self.config
        s, a, r, s2, d = _transitions(episodes, self.obs_keys)
        low, high = s.min(0).values, s.max(0).values
        self.obs_low.copy_(low)
        self.obs_scale.copy_(1.0 / (high - low).clamp(min=1e-6))
        gen = torch.Generator().manual_seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.lr)
        opt_v = torch.optim.Adam(self.v.parameters(), lr=cfg.lr)
        for _ in tqdm(range(cfg.iterations), desc="iql", disable=not progress, leave=False):
            i = torch.randint(0, len(s), (cfg.batch_size,), generator=gen)
            obs, nxt, sa = self._norm(s[i]), self._norm(s2[i]), torch.cat([self._norm(s[i]), a[i]], -1)
            with torch.no_grad():
                q_target = torch.minimum(self.q1_target(sa), self.q2_target(sa)).squeeze(-1)
                # IQL Eq. 3 target: r + γ (1 − done) V(s')
                backup = r[i] + cfg.discount * (1 - d[i]) * self.v(nxt).squeeze(-1)
            u = q_target - self.v(obs).squeeze(-1)
            # expectile regression L_2^τ(u) = |τ − 1(u < 0)| u² (IQL Eq. 5)
            loss_v = (torch.abs(cfg.expectile - (u < 0).float()) * u.pow(2)).mean()
            opt_v.zero_grad()
            loss_v.backward()
            opt_v.step()
            loss_q = (self.q1(sa).squeeze(-1) - backup).pow(2).mean() + (self.q2(sa).squeeze(-1) - backup).pow(2).mean()
            opt_q.zero_grad()
            loss_q.backward()
            opt_q.step()
            with torch.no_grad():
                for target, online in ((self.q1_target, self.q1), (self.q2_target, self.q2)):
                    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), cfg.target_update)
        return self


WeightMode = Literal["exp", "binary"]


def segment_weights(
    values: np.ndarray, horizon: int, beta: float = 3.0, mode: WeightMode = "exp", max_weight: float = 100.0
) -> np.ndarray:
    """Per-step weights from V along one episode: exp((V_{t+H} − V_t)/β), clipped; or 1(increment > 0).

    V_{t+H} past the end is the last step's value.
    """
    if beta <= 0:
        raise ValueError(f"beta must be positive, got {beta!r}")
    if horizon < 1:
        raise ValueError(f"horizon must be positive, got {horizon!r}")
    if mode not in ("exp", "binary"):
        raise ValueError(f"mode must be 'exp' or 'binary', got {mode!r}")
    values = np.asarray(values, np.float64)
    ahead = values[np.minimum(np.arange(len(values)) + horizon, len(values) - 1)]
    increment = ahead - values
    if mode == "binary":  # the authors' dataset loader: drop windows that do not raise the value
        return (increment > 0).astype(np.float32)
    # w_t = exp((V_{t+H} − V_t)/β)  (paper, intra-demo weighted loss)
    return np.minimum(np.exp(increment / beta), max_weight).astype(np.float32)


def fit_value(episodes: Sequence[Episode], config: IQLConfig | None, obs_keys: Sequence[str], progress: bool = False) -> IQLValue:
    """IQL fitted on ``episodes``, its V and Q reading ``obs_keys`` (sized from the first episode)."""
    first = episodes[0]
    return IQLValue(first.obs_array(obs_keys).shape[1], first.actions.shape[1], config, obs_keys).fit(episodes, progress)


def iql_weights(
    demos: Sequence[Episode] = (),
    config: IQLConfig | None = None,
    horizon: int = 16,
    beta: float = 3.0,
    mode: WeightMode = "exp",
    max_weight: float = 100.0,
    obs_keys: Sequence[str] | None = None,
    weight_demos: bool = False,
    progress: bool = False,
) -> Selector:
    """A selector that fits IQL on ``demos`` ∪ the episodes it is given and sets their step weights.

    ``compose(inter_demo(0.5), iql_weights(demos))`` is inter- then intra-demo selection.
    The returned episodes are copies with ``weights`` set; ``demos`` keep weight 1 unless
    ``weight_demos`` (then pass the demos through the selector too). V and Q read ``obs_keys``,
    by default every key but the camera frames: the values are learned from the state.
    """
    if beta <= 0:
        raise ValueError(f"beta must be positive, got {beta!r}")

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        if not episodes:
            return []
        pool = list(episodes) + ([] if weight_demos else list(demos))
        keys = obs_keys or pool[0].state_keys
        value = fit_value(pool, config, keys, progress)
        return [
            ep.replace(weights=segment_weights(value.value(ep.obs_array(keys)).numpy(), horizon, beta, mode, max_weight))
            for ep in episodes
        ]

    return select


def frame_mask(length: int, keep: Sequence[tuple[int, int]]) -> np.ndarray:
    """A per-step keep mask from [start, stop) frame ranges (manual intra-demo selection)."""
    mask = np.zeros(length, bool)
    for start, stop in keep:
        if not 0 <= start < stop <= length:
            raise ValueError(f"frame range [{start}, {stop}) is outside an episode of {length} steps")
        mask[start:stop] = True
    return mask


def mask_segments(annotations: Mapping[tuple[int, int], Sequence[tuple[int, int]]]) -> Selector:
    """A selector that applies hand-cut segments, keyed by (initial_state_id, attempt); others pass unchanged."""

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        return [ep.replace(mask=frame_mask(len(ep), annotations[ep.key])) if ep.key in annotations else ep for ep in episodes]

    return select

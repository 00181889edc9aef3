"""Hashed visitation counts: statistics, agreement with exact neighbour counts, transform."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from disa_iql.counts import VisitationCounter, VisitCountTransform


def _trajectories(episodes: int, steps: int, obs: int = 11, act: int = 5, seed: int = 0):
    """Random-walk trajectories: a stand-in for behaviour-policy datasets (``[E*T, .]``)."""
    g = torch.Generator().manual_seed(seed)
    start = torch.randn(episodes, 1, obs, generator=g)
    observation = start + 0.1 * torch.randn(episodes, steps, obs, generator=g).cumsum(1)
    action = torch.tanh(
        observation[..., :act] + 0.3 * torch.randn(episodes, steps, act, generator=g)
    )
    return observation.reshape(-1, obs), action.reshape(-1, act)


def _average_ranks(x: torch.Tensor) -> torch.Tensor:
    values, inverse = torch.unique(x, return_inverse=True)
    order = torch.argsort(x, stable=True)
    ranks = torch.empty_like(x, dtype=torch.float64)
    ranks[order] = torch.arange(x.numel(), dtype=torch.float64)
    sums = torch.zeros(values.numel(), dtype=torch.float64).index_add_(0, inverse, ranks)
    sizes = torch.bincount(inverse, minlength=values.numel())
    return (sums / sizes)[inverse]


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra, rb = _average_ranks(a.double()), _average_ranks(b.double())
    return torch.corrcoef(torch.stack([ra, rb]))[0, 1].item()


def test_median_count_in_the_tens_and_stats_reported():
    obs, act = _trajectories(episodes=2000, steps=50)  # 100k transitions, 16-D (s, a)
    stats = VisitationCounter().fit(obs, act)
    print(f"\ncount stats: {stats}")
    assert 10 <= stats.median_count < 100
    assert 0.0 <= stats.singleton_share < 0.2
    assert 100 < stats.occupied_bins < obs.shape[0]


def test_hashed_counts_rank_correlate_with_exact_radius_counts():
    obs, act = _trajectories(episodes=100, steps=30, obs=4, act=2)  # 3000 transitions
    counter = VisitationCounter(num_tables=7, target_median=30)
    counter.fit(obs, act)
    hashed = counter.counts(obs, act)
    x = counter._features(obs, act)
    dist = torch.cdist(x, x)
    # A bin is not centred on its points: the comparable ball holds about 3x the bin count.
    radius = dist.kthvalue(90, dim=1).values.median()
    exact = (dist <= radius).sum(1)
    rho = spearman(hashed, exact)
    print(f"\nSpearman rank correlation hashed vs exact radius-neighbour counts: {rho:.3f}")
    assert rho > 0.65


def test_fit_counts_equal_lookup_counts_and_unseen_pairs_get_zero():
    obs, act = _trajectories(episodes=50, steps=20)
    counter = VisitationCounter(bin_width=2.0)
    stats = counter.fit(obs, act)
    counts = counter.counts(obs, act)
    assert counts.dtype == torch.float32 and counts.shape == (obs.shape[0],)
    assert counts.min() >= 1 and counts.median().item() == stats.median_count
    far = counter.counts(obs[:4] + 1e3, act[:4])
    assert torch.equal(far, torch.zeros(4))


def test_not_scale_invariant_unlike_sign_simhash():
    """Points on one ray from the origin fall in different bins (SimHash would merge them)."""
    obs, act = _trajectories(episodes=50, steps=20)
    counter = VisitationCounter(num_tables=1, bin_width=1.0)
    counter.fit(obs, act)
    x = counter._features(obs[:1], act[:1])
    assert counter._bin_keys(x, 0) != counter._bin_keys(4 * x, 0)


def test_transform_writes_counts_into_sampled_batches():
    obs, act = _trajectories(episodes=40, steps=25)
    counter = VisitationCounter()
    counter.fit(obs, act)
    data = TensorDict({"observation": obs, "action": act}, [obs.shape[0]])
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(obs.shape[0]), batch_size=64)
    buffer.extend(data)
    buffer.append_transform(VisitCountTransform(counter))
    batch = buffer.sample()
    assert batch["visit_count"].shape == (64, 1)
    expected = counter.counts(obs, act)[batch["index"]]
    torch.testing.assert_close(batch["visit_count"].squeeze(-1), expected)

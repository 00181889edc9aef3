"""CQL(H) with the sampled-action term computed once, batched and optionally in bfloat16."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal
from torchrl.objectives import CQLLoss
from torchrl.objectives.utils import distance_loss

from disa_iql.losses.checks import check_finite
from disa_iql.losses.functional import FunctionalMLP, cat_keys, ensemble_forward

_PARAM_NAMES = (
    "actor_network_params",
    "qvalue_network_params",
    "target_actor_network_params",
    "target_qvalue_network_params",
)
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}


def cql_logsumexp(
    q_sampled: Tensor, log_density: Tensor, q_data: Tensor, temperature: float, weight: float
) -> Tensor:
    r"""CQL(H)'s conservative term per member and state, ``[E, B]``.

    :math:`w \, (T \log \sum_j \exp((Q(s, a_j) - \log \mu(a_j)) / T) - Q(s, a))`, the sum over
    *all* sampled actions :math:`a_j` of the state (``q_sampled`` ``[E, B, M]``) with their
    importance weights (``log_density`` ``[B, M]``); ``q_data`` ``[E, B]`` at dataset actions.
    """
    lse = torch.logsumexp((q_sampled - log_density) / temperature, dim=-1)
    return weight * (temperature * lse - q_data)


class FusedCQLLoss(CQLLoss):
    r""":class:`torchrl.objectives.CQLLoss` with CQL(H)'s log-sum-exp over all sampled actions.

    Differences from TorchRL 0.14's ``CQLLoss.cql_loss`` (upstream bugs, see the tests):

    * TorchRL takes the log-sum-exp over the 3 action sources once per sampled action (``[B*N,
      3]``, ``dim=-1``) and broadcasts it against ``Q(s, a)`` ``[B, 1]``; CQL(H) takes it over
      all ``3 N`` actions of each state. This loss does the latter (:func:`cql_logsumexp`).
    * Actions drawn from pi(.|s') are scored at s (as in the CQL paper's code and CORL), not at s'.

    Work done once per step: one actor pass on ``[s, s']``; the N sampled actions per source are
    drawn from those distributions (detached, as in CQL/CORL) instead of re-running the actor on
    ``N``-fold repeated states; one Q-ensemble call on all ``3 N`` sampled actions of each state,
    in ``precision`` (``"bf16"`` uses AMX matmuls on CPU, accumulated into float32
    parameters' gradients); dataset-action, policy-action and target Q calls at batch size.
    One reparameterised policy sample serves both ``loss_actor`` and ``loss_actor_bc``.

    Two options reproduce the authors' CQL (d3rlpy's ``CQLImpl``, docs/design.md section 8.2),
    both off by default:

    * ``max_q_backup=True``: the target is :math:`\max_j \min_i Q'_i(s', a_j)` over
      ``num_random`` actions :math:`a_j \sim \pi(\cdot|s')`, without the entropy term
      (d3rlpy takes the min over members first, TorchRL the max over actions first).
    * ``with_lagrange=True``: per member, the conservative term is
      :math:`w \max(0, \bar g_i - \tau)` with :math:`\bar g_i` the batch mean of
      :math:`T \log\sum_j \exp(\ldots) - Q_i(s, a)` and :math:`\tau` ``lagrange_thresh``;
      the Q loss adds :math:`\alpha' \sum_i` of it (:math:`\alpha'` detached) and
      ``loss_alpha_prime`` :math:`= -\alpha' \cdot \mathrm{mean}_i` (the term detached)
      raises :math:`\alpha' = \exp(\log\alpha')`, clipped to [0, 1e6], from 1. With
      :math:`\tau = 0` the term is never negative, so :math:`\alpha'` only grows. (TorchRL's
      ``alpha_prime_loss`` learns :math:`\alpha'` but never scales the Q loss by it.)

    Keyword Args:
        precision: ``"fp32"`` or ``"bf16"``, for the sampled-action Q evaluations only.
        **kwargs: CQLLoss arguments (``max_q_backup``, ``with_lagrange`` and
            ``lagrange_thresh`` as above).
    """

    def __init__(self, actor_network, qvalue_network, *, precision: str = "bf16", **kwargs):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
        super().__init__(actor_network, qvalue_network, **kwargs)
        if self.with_lagrange and self.reduction == "none":
            raise ValueError("with_lagrange=True needs a reduced loss: its term is a batch mean")
        obs_keys = list(self.actor_network.in_keys)
        if len(obs_keys) != 1 or list(self.qvalue_network.in_keys) != [
            *obs_keys,
            self.tensor_keys.action,
        ]:
            raise TypeError("FusedCQLLoss needs actor in_keys [obs] and Q in_keys [obs, action]")
        self.precision = precision
        self._qvalue_fn = FunctionalMLP(self.qvalue_network)

    def _q(
        self,
        params: TensorDictBase,
        state: Tensor,
        action: Tensor,
        dtype: torch.dtype | None = None,
    ) -> Tensor:
        """Q ensemble: state ``[..., obs_dim]``, action ``[..., act_dim]`` -> ``[E, ...]``."""
        x = torch.cat([state, action], -1)
        lead = x.shape[:-1]
        q = ensemble_forward(self._qvalue_fn.layers(params), x.reshape(-1, x.shape[-1]), dtype)
        return q.reshape(q.shape[0], *lead)

    def _sampled_q(self, state: Tensor, dist: TanhNormal, act_dim: int) -> tuple[Tensor, Tensor]:
        """Q at N uniform, N pi(.|s) and N pi(.|s') actions of each state: ``[E, B, 3N]``, and
        their log-densities ``[B, 3N]``. ``dist`` is the detached policy at ``[s, s']`` ``[2B]``;
        the sampled actions carry no gradient (CQL, CORL)."""
        batch, num = state.shape[0], self.num_random
        with torch.no_grad():
            policy, log_pi = dist.sample_and_log_prob((num,))  # [N, 2B, A], [N, 2B]
            policy = policy.unflatten(1, (2, batch)).permute(2, 1, 0, 3).flatten(1, 2)
            log_pi = log_pi.unflatten(1, (2, batch)).permute(2, 1, 0).flatten(1, 2)
            uniform = torch.rand(batch, num, act_dim, dtype=state.dtype, device=state.device)
            uniform = uniform * 2 - 1
            log_uniform = torch.full_like(uniform[..., 0], -act_dim * math.log(2.0))
        actions = torch.cat([uniform, policy], 1)  # [B, 3N, A]: uniform | pi(s) | pi(s')
        states = state.unsqueeze(1).expand(-1, 3 * num, -1)
        q = self._q(self.qvalue_network_params, states, actions, PRECISIONS[self.precision])
        return q, torch.cat([log_uniform, log_pi], 1)

    def _max_q_value(self, next_state: Tensor, dist: TanhNormal, batch: int) -> Tensor:
        """The max-Q backup value ``max_j min_i Q'_i(s', a_j)`` ``[B]``, over ``num_random``
        actions drawn from ``dist`` (the detached policy at ``[s, s']``) at s'."""
        actions = dist.sample((self.num_random,))[:, batch:]  # [N, B, A]
        states = next_state.expand(self.num_random, -1, -1)
        q = self._q(self.target_qvalue_network_params, states, actions)  # [E, N, B]
        return q.min(0)[0].max(0)[0]

    def _lagrange_terms(self, gap: Tensor) -> dict[str, Tensor]:
        """``loss_cql`` and ``loss_alpha_prime`` of the Lagrange form (class docstring) from
        the unweighted per-sample gap ``[E, B]``, and ``alpha_prime`` (logged)."""
        member = self.min_q_weight * (gap.mean(-1) - self.target_action_gap).clamp_min(0)
        alpha_prime = self.log_alpha_prime.exp().clamp(0.0, 1e6)
        return {
            "loss_cql": (alpha_prime.detach() * member).sum(),
            "loss_alpha_prime": -(alpha_prime * member.detach()).mean(),
            "alpha_prime": alpha_prime.detach(),
        }

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_finite(tensordict, self.in_keys)
        keys = self.tensor_keys
        state = cat_keys(tensordict, self.actor_network.in_keys)
        next_state = cat_keys(tensordict.get("next"), self.actor_network.in_keys)
        data_action = tensordict.get(keys.action)
        batch = state.shape[0]
        alpha = self._alpha

        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network, preserve_module_state=False),
        ):
            obs = {self.actor_network.in_keys[0]: torch.cat([state, next_state])}
            dist_params = self.actor_network.get_dist_params(TensorDict(obs, [2 * batch]))
        dist = self.actor_network.build_dist_from_params(dist_params[:batch])
        detached = self.actor_network.build_dist_from_params(dist_params.detach())
        action, log_prob = dist.rsample_and_log_prob()

        # Target: r + gamma (1 - d) min_i Q'_i(s', a'), a' ~ pi(.|s') (no grad).
        with torch.no_grad():
            if self.max_q_backup:
                next_value = self._max_q_value(next_state, detached, batch)
            else:
                next_action, next_log_prob = detached.sample_and_log_prob()
                next_action, next_log_prob = next_action[batch:], next_log_prob[batch:]
                next_q = self._q(self.target_qvalue_network_params, next_state, next_action)
                next_value = next_q.min(0)[0]
                if not self.deterministic_backup:
                    next_value = next_value - alpha * next_log_prob
            target = self.value_estimator.value_estimate(
                tensordict, next_value=next_value.unsqueeze(-1)
            ).squeeze(-1)

        q_data = self._q(self.qvalue_network_params, state, data_action)  # [E, B]
        loss_qvalue = distance_loss(q_data, target.expand_as(q_data), self.loss_function).sum(0)
        tensordict.set(keys.priority, (q_data - target).pow(2).detach().max(0).values)

        q_sampled, log_density = self._sampled_q(state, detached, data_action.shape[-1])
        gap = cql_logsumexp(q_sampled, log_density, q_data, self.temperature, 1.0)  # [E, B]
        cql = self.min_q_weight * gap
        tensordict.set(keys.cql_q1_loss, cql[0])
        tensordict.set(keys.cql_q2_loss, cql[1])

        q_pi = self._q(self.qvalue_network_params.detach(), state, action)
        loss_actor = alpha * log_prob - q_pi.min(0)[0]
        loss_actor_bc = alpha * log_prob - dist.log_prob(data_action)

        out = {
            "loss_actor": self._reduce_loss(loss_actor, tensordict=tensordict),
            "loss_actor_bc": self._reduce_loss(loss_actor_bc, tensordict=tensordict),
            "loss_qvalue": self._reduce_loss(loss_qvalue, tensordict=tensordict),
            "loss_alpha": self.alpha_loss(
                {keys.log_prob: log_prob.detach()}, mask_tensordict=tensordict
            )[0],
        }
        if self.with_lagrange:
            out |= self._lagrange_terms(gap)
        else:
            out["loss_cql"] = self._reduce_loss(cql.sum(0), tensordict=tensordict)
        td_loss = self._output(out, log_prob, tensordict)
        self._clear_weakrefs(tensordict, td_loss, *_PARAM_NAMES)
        return td_loss

    def _output(self, out: dict, log_prob: Tensor, tensordict: TensorDictBase) -> TensorDict:
        """Assemble the output like TorchRL's CQLLoss."""
        if self.reduction == "none":
            td_loss = TensorDict(out, batch_size=tensordict.batch_size)
            if self.scalar_output_mode == "non_tensor":
                td_loss.set_non_tensor("alpha", self._alpha)
                td_loss.set_non_tensor("entropy", -log_prob.detach().mean())
            return td_loss
        return TensorDict({**out, "alpha": self._alpha, "entropy": -log_prob.detach().mean()})

"""Record per-env forward histories in batched envs and hand out finished episodes."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from disa_iql.behavior.backstep import ForwardEpisode


class EpisodeRecorder:
    """Keeps the pose, velocities and actions of the running episode of each of B envs.

    Call :meth:`start` with the reset tensordict, then :meth:`record` after every step with
    the env action (env units, [B, 5]) and the ``next`` tensordict; ``record`` returns the
    episodes that ended at this step. Envs that ended must be restarted with :meth:`start`
    (with a ``mask``) once reset.
    """

    def __init__(
        self,
        n_envs: int,
        max_steps: int,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        self.n, self.t_max = n_envs, max_steps
        kw = {"dtype": dtype, "device": device}
        self.com = torch.zeros(n_envs, max_steps + 1, 2, **kw)
        self.heading = torch.zeros(n_envs, max_steps + 1, **kw)
        self.com_vel = torch.zeros(n_envs, max_steps + 1, 2, **kw)
        self.heading_rate = torch.zeros(n_envs, max_steps + 1, **kw)
        self.action = torch.zeros(n_envs, max_steps, 5, **kw)
        self.length = torch.zeros(n_envs, dtype=torch.int64, device=device)

    def _write(self, td: TensorDictBase, rows: torch.Tensor, t: torch.Tensor) -> None:
        self.com[rows, t] = td.get("com")[rows]
        self.heading[rows, t] = td.get("heading")[rows]
        self.com_vel[rows, t] = td.get("com_vel")[rows]
        self.heading_rate[rows, t] = td.get("heading_rate")[rows]

    def start(self, td: TensorDictBase, mask: torch.Tensor | None = None) -> None:
        """Begin new episodes in the envs where ``mask`` ([B] bool) is True (all if None)."""
        rows = torch.arange(self.n, device=self.length.device)
        if mask is not None:
            rows = rows[mask]
        self.length[rows] = 0
        self._write(td, rows, torch.zeros_like(rows))

    def record(self, action: torch.Tensor, nxt: TensorDictBase) -> list[ForwardEpisode]:
        """Append one step for every env; return the episodes that are done after it."""
        rows = torch.arange(self.n, device=self.length.device)
        self.action[rows, self.length] = action.to(self.action.dtype)
        self.length += 1
        self._write(nxt, rows, self.length)
        done = nxt.get("done").reshape(-1)
        return [self.episode(i) for i in done.nonzero().flatten().tolist()]

    def episode(self, i: int) -> ForwardEpisode:
        """The episode recorded so far in env ``i`` (a copy)."""
        n = int(self.length[i])
        a = self.action[i, :n]
        return ForwardEpisode(
            com=self.com[i, : n + 1].clone(),
            heading=self.heading[i, : n + 1].clone(),
            com_vel=self.com_vel[i, : n + 1].clone(),
            heading_rate=self.heading_rate[i, : n + 1].clone(),
            bias=a[:, :4].clone(),
            direction=torch.where(a[:, 4] >= 0, 1.0, -1.0).to(a.dtype),
        )

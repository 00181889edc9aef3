"""Lean evaluation of TorchRL MLPs from their functional parameter TensorDicts.

TorchRL losses keep each network's weights in a parameter TensorDict (``<name>_params``, with a
leading ensemble dim for Q ensembles) and evaluate it with ``to_module`` and ``vmap``, which
costs more Python time than the matmuls at batch 256. :class:`FunctionalMLP` reads the same
leaves and runs the Linear/ReLU stack directly (``addmm``, or ``baddbmm`` across an ensemble),
so gradients reach the TorchRL parameters and ``SoftUpdate`` / ``set_keys`` keep working.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torch.nn import functional as F
from torchrl.modules import MLP


def cat_keys(tensordict: TensorDictBase, keys: Sequence[NestedKey]) -> Tensor:
    """The network input: ``keys`` concatenated on the last dim, as torchrl's MLP does."""
    if len(keys) == 1:
        return tensordict.get(keys[0])
    return torch.cat([tensordict.get(key) for key in keys], -1)


class FunctionalMLP:
    """The Linear/ReLU stack of ``network``: one torchrl ``MLP`` or a single ``nn.Linear``.

    Args:
        network: a module holding one :class:`torchrl.modules.MLP` with ReLU activations (the
            builders of :mod:`disa_iql.networks`) or one ``nn.Linear``, and no other
            parameters than those named in ``extra``; parameter keys are resolved relative to
            ``network``.
        extra: names (last component) of parameters outside the MLP that the caller reads
            itself, e.g. ``log_std_param`` of a state-independent scale.
    """

    def __init__(self, network: nn.Module, extra: Sequence[str] = ()) -> None:
        linears = [name for name, m in network.named_modules() if isinstance(m, nn.Linear)]
        mlps = [m for m in network.modules() if isinstance(m, MLP)]
        if len(mlps) > 1 or (not mlps and len(linears) != 1):
            raise TypeError(f"expected one torchrl MLP or nn.Linear in {type(network).__name__}")
        for layer in mlps[0].children() if mlps else ():
            if not isinstance(layer, nn.Linear | nn.ReLU):
                raise TypeError(f"FunctionalMLP supports Linear/ReLU MLPs, got {layer}")
        others = [n for n, _ in network.named_parameters() if n.rsplit(".", 1)[-1] in extra]
        if len(list(network.parameters())) != 2 * len(linears) + len(others):
            raise TypeError("the network has parameters outside its Linear layers")
        self.keys = [tuple(name.split(".")) for name in linears]

    def layers(self, params: TensorDictBase) -> list[tuple[Tensor, Tensor]]:
        """``(weight [E, out, in], bias [E, out])`` per layer of an ensemble's parameters
        (``params`` of batch shape ``[E]``; ``[]`` is read as ``E = 1``)."""
        if params.ndim == 0:
            params = params.unsqueeze(0)
        return [(params.get((*key, "weight")), params.get((*key, "bias"))) for key in self.keys]

    def __call__(self, params: TensorDictBase, x: Tensor) -> Tensor:
        """One network (parameters without ensemble dim): ``[..., in] -> [..., out]``."""
        keys = self.keys
        return _linear_relu(
            [(params.get((*k, "weight")), params.get((*k, "bias"))) for k in keys], x
        )


def ensemble_forward(
    layers: Sequence[tuple[Tensor, Tensor]], x: Tensor, dtype: torch.dtype | None = None
) -> Tensor:
    """Evaluate an MLP ensemble: ``x`` ``[E, R, in]`` (or shared ``[R, in]``) -> ``[E, R, out]``.

    With ``dtype`` (e.g. ``torch.bfloat16``) weights and activations are cast to it and the
    result cast back to ``x``'s dtype; gradients flow to the float32 parameters. In low
    precision each member runs its own ``addmm`` (oneDNN/AMX), which is faster than ``bmm``.
    """
    out_dtype = x.dtype
    if dtype is not None:
        x = x.to(dtype)
        layers = [(w.to(dtype), b.to(dtype)) for w, b in layers]
        outs = []
        for e in range(layers[0][0].shape[0]):
            member = [(w[e], b[e]) for w, b in layers]
            outs.append(_linear_relu(member, x if x.ndim == 2 else x[e]))
        return torch.stack(outs).to(out_dtype)
    num = layers[0][0].shape[0]
    h = x.expand(num, *x.shape) if x.ndim == 2 else x
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        h = torch.baddbmm(b.unsqueeze(-2), h, w.transpose(-1, -2))
        if i < last:
            h = F.relu(h, inplace=True)
    return h.to(out_dtype)  # float32 under bf16 autocast (only the matmuls run in bf16)


def _linear_relu(layers: Sequence[tuple[Tensor, Tensor]], h: Tensor) -> Tensor:
    """``(weight [out, in], bias [out])`` layers, ReLU between: ``[..., in] -> [..., out]``,
    the output in the input's dtype (float32 under bf16 autocast)."""
    out_dtype, last = h.dtype, len(layers) - 1
    for i, (w, b) in enumerate(layers):
        h = F.linear(h, w, b)
        if i < last:
            h = F.relu(h, inplace=True)
    return h.to(out_dtype)

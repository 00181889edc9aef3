"""Behaviour cloning: TorchRL's ``BCLoss`` with the annotation its base class expects."""

from __future__ import annotations

from tensordict.nn import TensorDictParams
from torchrl.objectives import BCLoss


class AnnotatedBCLoss(BCLoss):
    """:class:`torchrl.objectives.BCLoss`, unchanged, with the class annotation
    ``target_actor_network_params`` declared.

    TorchRL 0.14.1's ``LossModule.convert_to_functional`` warns once per construction (a
    900-character ``UserWarning``) for each of ``<name>``, ``<name>_params`` and
    ``target_<name>_params`` missing from the class annotations; ``BCLoss`` declares only the
    first two. Declaring the third is the fix the warning asks for, at its source.
    """

    target_actor_network_params: TensorDictParams

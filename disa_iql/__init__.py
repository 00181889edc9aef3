"""DiSA-IQL zoo: offline RL for soft snake robot control, built on TorchRL."""

__version__ = "0.1.0"

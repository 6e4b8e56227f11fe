"""PyTorch 360SD-Net (Wang et al., ICRA 2020): model, trainer, ONNX export. See SPEC.md."""

from .config import ModelConfig
from .model import SD360Net

__all__ = ["ModelConfig", "SD360Net"]

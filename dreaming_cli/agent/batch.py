"""A training batch: what the replay samples, on the update's device."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Batch:
    """B sequences of L steps; `action[:, t]` led into `image[:, t]`, `reward[:, t]` came with it."""

    image: torch.Tensor  # uint8 (B, L, H, W, 3)
    action: torch.Tensor  # float (B, L, A)
    reward: torch.Tensor  # float (B, L)

    def tensors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.image, self.action, self.reward

    @classmethod
    def from_numpy(cls, data: dict, device: torch.device | str) -> "Batch":
        return cls(
            image=torch.as_tensor(data["image"], device=device),
            action=torch.as_tensor(data["action"], device=device, dtype=torch.float32),
            reward=torch.as_tensor(data["reward"], device=device, dtype=torch.float32),
        )

"""The networks of the modular agent (paper, Appendix A; REFERENCE.md "Features", "Learning").

- ``Autoencoder``: encoder of 4 conv layers (4x4 kernels, stride 2, padding 1, ReLU; channels
  1 -> 16 -> 32 -> 64 -> 128, 128 px -> 8 px) and a linear 8192 -> 256 (+ ReLU): the latent L.
  The decoder mirrors it (linear 256 -> 8192 + ReLU, 4 transposed convs, sigmoid output).
- ``Actor``: push-target actor, 260 inputs (256 standardised latent + 4 edge distances / 0.5),
  400 - 300 hidden ReLU, tanh output of 2 (theta, d in unit range).
- ``Critic``: Q(s, a) on any state vector (the full state for the asymmetric critic, the actor's
  input for the symmetric one) with the action appended, 400 - 300 hidden.
- ``ObstacleRegressor``: push-obstacle angle from the standardised latent, 256 -> 400 -> 300 -> 1;
  the output is read as theta = pi * tanh(y).
- ``QNet``: one SplitDQN Q-network of a primitive: its latent plus its (unit-range) action.
- ``Standardizer``: mean / std fitted on training latents, applied before the actors.

Sizes are parameters so tests can build tiny versions; the defaults are the paper's.
"""

from __future__ import annotations

import math

import torch
from torch import nn

LATENT_DIM = 256
EDGE_SCALE = 0.5  # edge distances are divided by this (REFERENCE: "each /0.5")


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = n_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    def __init__(self, image_px: int = 128, latent_dim: int = LATENT_DIM, channels=(16, 32, 64, 128)):
        super().__init__()
        if image_px % 16:
            raise ValueError(f"Encoder: image side must be a multiple of 16, got {image_px}")
        layers: list[nn.Module] = []
        c_in = 1
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 4, stride=2, padding=1), nn.ReLU()]
            c_in = c
        self.conv = nn.Sequential(*layers)
        self.feat_side = image_px // 16
        self.feat_shape = (channels[-1], self.feat_side, self.feat_side)
        self.fc = nn.Linear(channels[-1] * self.feat_side**2, latent_dim)

    def forward(self, V: torch.Tensor) -> torch.Tensor:
        """V: N x 1 x P x P (or N x P x P) in [0, 1] -> N x latent_dim."""
        if V.dim() == 3:
            V = V.unsqueeze(1)
        return torch.relu(self.fc(self.conv(V).flatten(1)))


class Decoder(nn.Module):
    def __init__(self, image_px: int = 128, latent_dim: int = LATENT_DIM, channels=(16, 32, 64, 128)):
        super().__init__()
        self.feat_shape = (channels[-1], image_px // 16, image_px // 16)
        self.fc = nn.Linear(latent_dim, int(math.prod(self.feat_shape)))
        rev = list(channels[::-1]) + [1]
        layers: list[nn.Module] = []
        for i in range(len(rev) - 1):
            layers.append(nn.ConvTranspose2d(rev[i], rev[i + 1], 4, stride=2, padding=1))
            if i < len(rev) - 2:
                layers.append(nn.ReLU())
        self.deconv = nn.Sequential(*layers)

    def logits(self, z: torch.Tensor) -> torch.Tensor:
        """The output before the sigmoid (for a numerically safe loss)."""
        return self.deconv(torch.relu(self.fc(z)).view(-1, *self.feat_shape))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(z))


class Autoencoder(nn.Module):
    def __init__(self, image_px: int = 128, latent_dim: int = LATENT_DIM, channels=(16, 32, 64, 128)):
        super().__init__()
        self.encoder = Encoder(image_px, latent_dim, channels)
        self.decoder = Decoder(image_px, latent_dim, channels)

    def forward(self, V: torch.Tensor) -> torch.Tensor:
        if V.dim() == 3:
            V = V.unsqueeze(1)
        return self.decoder(self.encoder(V))

    def logits(self, V: torch.Tensor) -> torch.Tensor:
        if V.dim() == 3:
            V = V.unsqueeze(1)
        return self.decoder.logits(self.encoder(V))


class Standardizer(nn.Module):
    """x -> (x - mean) / std, the statistics stored as buffers (saved with the state_dict)."""

    def __init__(self, dim: int = LATENT_DIM, eps: float = 1e-2):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.eps = eps

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> "Standardizer":
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0).clamp_min(self.eps))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class Actor(nn.Module):
    """Push-target actor. forward() returns the tanh output; ``pre_tanh`` the layer before it
    (the paper penalises its mean magnitude above 1)."""

    def __init__(self, n_in: int = LATENT_DIM + 4, hidden=(400, 300), n_out: int = 2):
        super().__init__()
        self.net = _mlp(n_in, tuple(hidden), n_out)

    def pre_tanh(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))

    # policy_action() gives the unit action, in [-1, 1] per parameter (the primitive's action
    # space maps it to its range).
    outputs_unit = True

    def policy_action(self, z: torch.Tensor, edge_distances: torch.Tensor) -> torch.Tensor:
        """The unit action (B x n_out, in [-1, 1]) for standardised latents and the target's
        four table-edge distances (m, B x 4)."""
        return self.forward(torch.cat([z, edge_distances.to(z.dtype) / EDGE_SCALE], dim=1))


class Critic(nn.Module):
    def __init__(self, state_dim: int, action_dim: int = 2, hidden=(400, 300)):
        super().__init__()
        self.net = _mlp(state_dim + action_dim, tuple(hidden), 1)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([s, a], dim=1)).squeeze(1)


class ObstacleRegressor(nn.Module):
    """Push-obstacle angle regressor; ``angle()`` gives theta in (-pi, pi)."""

    def __init__(self, n_in: int = LATENT_DIM, hidden=(400, 300)):
        super().__init__()
        self.net = _mlp(n_in, tuple(hidden), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(1)

    def angle(self, x: torch.Tensor) -> torch.Tensor:
        return math.pi * torch.tanh(self.forward(x))

    # policy_action() gives theta itself, in radians.
    outputs_unit = False

    def policy_action(self, z: torch.Tensor, edge_distances: torch.Tensor) -> torch.Tensor:
        """theta (B x 1, radians) for standardised latents (edges unused)."""
        return self.angle(z)[:, None]


def cosine_angle_loss(theta_hat: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """The paper's push-obstacle loss, 1 - cos(theta_hat - theta), averaged."""
    return (1.0 - torch.cos(theta_hat - theta)).mean()


class QNet(nn.Module):
    """SplitDQN Q-network of one primitive: Q(L, a) with a in unit range (action_dim may be 0)."""

    def __init__(self, latent_dim: int = LATENT_DIM, action_dim: int = 0, hidden=(400, 300)):
        super().__init__()
        self.action_dim = action_dim
        self.net = _mlp(latent_dim + action_dim, tuple(hidden), 1)

    def forward(self, z: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        x = z if self.action_dim == 0 else torch.cat([z, a], dim=1)
        return self.net(x).squeeze(1)


class DiscreteQNet(nn.Module):
    """SDQN ([23], the paper's discrete baseline): one primitive's Q-value for each of ``bins``
    push directions theta_k = -pi + 2 pi k / bins, from its latent. A push-target
    (``action_dim`` 2) always pushes the longest distance (unit d = +1).

    It is both the primitive's policy and its Q-network in a bundle: ``policy_action`` gives
    the unit action of the best direction, and ``forward(z, u)`` the Q-value of the direction
    u names (so the modular agent picks the primitive whose best direction is worth most)."""

    outputs_unit = True

    def __init__(self, latent_dim: int = LATENT_DIM, bins: int = 16, action_dim: int = 1, hidden=(400, 300)):
        super().__init__()
        if action_dim not in (1, 2):
            raise ValueError("DiscreteQNet.action_dim must be 1 (theta) or 2 (theta, d)")
        self.bins, self.action_dim = bins, action_dim
        self.net = _mlp(latent_dim, tuple(hidden), bins)

    def q_values(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)

    def unit_of(self, k: torch.Tensor) -> torch.Tensor:
        theta_u = -1.0 + 2.0 * k.to(torch.float32) / self.bins
        cols = [theta_u] + ([torch.ones_like(theta_u)] if self.action_dim == 2 else [])
        return torch.stack(cols, dim=1)

    def bin_of(self, u: torch.Tensor) -> torch.Tensor:
        return torch.round((u[:, 0] + 1.0) * self.bins / 2.0).long() % self.bins

    def policy_action(self, z: torch.Tensor, edge_distances: torch.Tensor) -> torch.Tensor:
        return self.unit_of(self.q_values(z).argmax(dim=1))

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.q_values(z).gather(1, self.bin_of(u)[:, None])[:, 0]


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- (1 - tau) target + tau source."""
    with torch.no_grad():
        for pt, ps in zip(target.parameters(), source.parameters()):
            pt.mul_(1.0 - tau).add_(ps, alpha=tau)

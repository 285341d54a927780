"""Exports a Stable-Baselines3 SAC actor (model.zip) as TorchScript whose forward(obs) returns
(mean, log_std) of the pre-tanh Gaussian: the layout `selftransfer eval --checkpoint`,
`render --checkpoint` and `train --advisor` take."""
import sys

import torch
from stable_baselines3 import SAC


class Actor(torch.nn.Module):
    def __init__(self, actor):
        super().__init__()
        self.latent_pi, self.mu, self.log_std = actor.latent_pi, actor.mu, actor.log_std

    def forward(self, obs):
        h = self.latent_pi(obs)
        return self.mu(h), self.log_std(h).clamp(-20.0, 2.0)


model = SAC.load(sys.argv[1], device="cpu")
actor = Actor(model.policy.actor).eval()
obs_dim = model.observation_space.shape[0]
torch.jit.script(actor).save(sys.argv[2])
x = torch.zeros(1, obs_dim)
print(sys.argv[2], "mean at obs 0:", actor(x)[0].tolist())

"""Dreamer's world model: a recurrent state-space model (RSSM; Hafner et al. 2019, PlaNet, and 2020,
Dreamer) with an MLP encoder and decoder for a flat observation (the lidar), reward and continue
heads, and its loss, the negative ELBO.

The latent state s_t = (h_t, z_t) has a deterministic part h_t (a GRU's state, ``deter`` units) and
a stochastic part z_t (``stoch`` Gaussians as in Dreamer V1, or ``stoch`` categorical variables of
``classes`` classes each, one-hot, as in DreamerV2/V3):

    sequence model   h_t = f_φ(h_{t−1}, z_{t−1}, a_{t−1})            `RSSM.img_step` (a GRU cell)
    prior            ẑ_t ~ p_φ(ẑ_t | h_t)                             `RSSM.img_step`, `RSSM.imagine_step`
    posterior        z_t ~ q_φ(z_t | h_t, e_t),  e_t = enc_φ(o_t)      `rssm_step`, `RSSM.obs_step`, `RSSM.observe`
    open loop        h_t, ẑ_t from the actions alone, no o_t seen         `WorldModel.open_loop`
    decoder          p_φ(o_t | s_t) = N(symlog o_t; dec_φ(s_t), 1)     `WorldModel.decoder`
    reward           p_φ(r_t | s_t) = N(symlog r_t; rew_φ(s_t), 1)     `WorldModel.reward`
    continue         p_φ(c_t | s_t) = Bernoulli(σ(cont_φ(s_t)))        `WorldModel.cont`, c_t = 1 − terminal_t

A replayed sequence stores at step t the observation o_t, the action a_{t−1} that led to it, the
reward r_t received on arriving, ``first`` (o_t began an episode: the state and the previous action
are reset to zero before the step) and ``terminal``. The world model minimises, averaged over the
batch and time (`WorldModel.loss`),

    L(φ) = E_t[ ‖dec_φ(s_t) − symlog o_t‖² + (rew_φ(s_t) − symlog r_t)² − ln p_φ(c_t | s_t) + β·L_KL ]

    L_KL = α·max(F, KL[sg(q_t) ‖ p_t]) + (1 − α)·max(F, KL[q_t ‖ sg(p_t)])          `kl_loss`

the first three terms the reconstruction part of the ELBO (Gaussians of unit variance, up to a
constant and a factor ½), the KL term its regulariser. Beyond Dreamer V1, each named:

- **symlog** (DreamerV3, eq. 9): symlog(x) = sign(x)·ln(1 + |x|) squashes the targets, so ranges
  in metres or a crash penalty of −5 need no hand-tuned scale (`symlog`, `symexp`).
- **KL balancing** (DreamerV2, Algorithm 2): α = ``kl_balance`` = 0.8 trains the prior towards the
  posterior faster than the posterior towards the prior (sg = stop gradient): the prior, which
  imagination runs on, learns the dynamics instead of the posterior forgetting the observation.
- **free nats / free bits** (Dreamer V1 with F = 3 nats as racing_dreamer; DreamerV3 clips each
  step, as here): below F nats the KL term gives no gradient, so the model spends its capacity on
  reconstruction first.
- **LayerNorm + SiLU** hidden layers (DreamerV3): steadier gradients at the small batches a CPU affords.
- **unimix** (DreamerV3): categorical latents mix 1 % uniform into their probabilities, so no KL
  term becomes infinite and a class never dies.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MIN_STD = 0.1  # Dreamer V1: the Gaussian latents' standard deviation is softplus(x) + 0.1
UNIMIX = 0.01  # DreamerV3: share of the uniform distribution mixed into categorical latents


def symlog(x: torch.Tensor) -> torch.Tensor:
    """symlog(x) = sign(x)·ln(1 + |x|)."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    """symexp(x) = sign(x)·(exp|x| − 1), the inverse of `symlog`."""
    return torch.sign(x) * torch.expm1(x.abs())


def dense(n_in: int, n_out: int) -> nn.Sequential:
    """Linear → LayerNorm → SiLU (DreamerV3's hidden layer)."""
    return nn.Sequential(nn.Linear(n_in, n_out), nn.LayerNorm(n_out), nn.SiLU())


def mlp_head(n_in: int, hidden: int, layers: int, n_out: int) -> nn.Sequential:
    """``layers`` `dense` layers of ``hidden`` units, then a linear output of ``n_out``."""
    sizes = [n_in] + [hidden] * layers
    return nn.Sequential(*(dense(a, b) for a, b in zip(sizes[:-1], sizes[1:])), nn.Linear(sizes[-1], n_out))


# ----------------------------------------------------------------------------------------------
# The stochastic latent: statistics, samples, modes and KL
# ----------------------------------------------------------------------------------------------
class Latent:
    """The stochastic state's distribution, given as its statistics: a tensor ``(..., 2·stoch)`` of
    mean and raw standard deviation (Gaussian), or ``(..., stoch·classes)`` of logits (categorical)."""

    def __init__(self, stoch: int, classes: int):
        self.stoch, self.classes = stoch, classes
        self.size = stoch * classes if classes else stoch  # of z, flattened
        self.stats_size = stoch * classes if classes else 2 * stoch

    def _gaussian(self, stats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw_std = stats.chunk(2, -1)
        return mean, F.softplus(raw_std) + MIN_STD

    def _log_probs(self, stats: torch.Tensor) -> torch.Tensor:
        """log of (1 − u)·softmax(logits) + u/K per variable, ``(..., stoch, classes)`` (unimix)."""
        probs = torch.softmax(stats.unflatten(-1, (self.stoch, self.classes)), -1)
        return torch.log((1 - UNIMIX) * probs + UNIMIX / self.classes)

    def sample(self, stats: torch.Tensor) -> torch.Tensor:
        """A reparameterised sample: mean + std·ε, or a one-hot sample with straight-through gradients."""
        if not self.classes:
            mean, std = self._gaussian(stats)
            return mean + std * torch.randn_like(std)
        probs = self._log_probs(stats).exp()
        index = torch.multinomial(probs.flatten(0, -2), 1).view(probs.shape[:-1])
        one_hot = F.one_hot(index, self.classes).to(probs.dtype)
        return (one_hot + probs - probs.detach()).flatten(-2)

    def mode(self, stats: torch.Tensor) -> torch.Tensor:
        """The most probable z: the mean, or each variable's most probable class (one-hot)."""
        if not self.classes:
            return self._gaussian(stats)[0]
        index = self._log_probs(stats).argmax(-1)
        return F.one_hot(index, self.classes).to(stats.dtype).flatten(-2)

    def kl(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """KL[q ‖ p] in nats, summed over the latent variables: shape ``q.shape[:-1]``."""
        if not self.classes:
            (mq, sq), (mp, sp) = self._gaussian(q), self._gaussian(p)
            return (torch.log(sp / sq) + (sq ** 2 + (mq - mp) ** 2) / (2 * sp ** 2) - 0.5).sum(-1)
        log_q, log_p = self._log_probs(q), self._log_probs(p)
        return (log_q.exp() * (log_q - log_p)).sum((-2, -1))


def kl_loss(latent: Latent, post: torch.Tensor, prior: torch.Tensor, balance: float, free_nats: float) -> tuple[
        torch.Tensor, torch.Tensor]:
    """L_KL = α·E[max(F, KL[sg(q) ‖ p])] + (1 − α)·E[max(F, KL[q ‖ sg(p)])], α = ``balance``, F =
    ``free_nats``, each step clipped on its own, E the mean over all steps. Returns (L_KL, E[KL[q ‖ p]])."""
    prior_term = latent.kl(post.detach(), prior).clamp(min=free_nats).mean()
    post_term = latent.kl(post, prior.detach()).clamp(min=free_nats).mean()
    with torch.no_grad():
        kl = latent.kl(post, prior).mean()
    return balance * prior_term + (1 - balance) * post_term, kl


# ----------------------------------------------------------------------------------------------
# The RSSM
# ----------------------------------------------------------------------------------------------
class RSSM(nn.Module):
    """The sequence model, prior and posterior (module docstring). States are tensors ``h`` (…, deter)
    and ``z`` (…, `Latent.size`); a feature, the input of every head, is ``cat(h, z)``."""

    def __init__(self, embed_dim: int, act_dim: int, deter: int, stoch: int, classes: int, hidden: int):
        super().__init__()
        self.latent = Latent(stoch, classes)
        self.deter = deter
        self.feat_size = deter + self.latent.size
        self.img_in = dense(self.latent.size + act_dim, hidden)
        self.gru = nn.GRUCell(hidden, deter)
        self.prior_net = mlp_head(deter, hidden, 1, self.latent.stats_size)
        self.post_net = mlp_head(deter + embed_dim, hidden, 1, self.latent.stats_size)

    def initial(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The state before an episode's first step: zeros."""
        return torch.zeros(batch, self.deter), torch.zeros(batch, self.latent.size)

    def img_step(self, h, z, action) -> tuple[torch.Tensor, torch.Tensor]:
        """h_t = f(h_{t−1}, z_{t−1}, a_{t−1}) and the prior's statistics of ẑ_t: (h_t, prior_t)."""
        h = self.gru(self.img_in(torch.cat([z, action], -1)), h)
        return h, self.prior_net(h)

    def obs_step(self, h, z, action, embed, sample: bool = True):
        """One filtering step: `rssm_step`, then z_t from the posterior q(z_t | h_t, e_t) (its mode when
        not ``sample``). Returns (h_t, z_t, prior_t, post_t)."""
        h, prior, post = rssm_step(self, h, z, action, embed)
        return h, self.latent.sample(post) if sample else self.latent.mode(post), prior, post

    def imagine_step(self, h, z, action) -> tuple[torch.Tensor, torch.Tensor]:
        """One imagined step: `img_step`, then ẑ_t sampled from the prior. Returns (h_t, ẑ_t)."""
        h, prior = self.img_step(h, z, action)
        return h, self.latent.sample(prior)

    def observe(self, embed: torch.Tensor, prev_action: torch.Tensor, first: torch.Tensor, context: int | None = None,
                sample: bool = True) -> dict:
        """Filter a batch of sequences, ``embed`` (B, T, E), ``prev_action`` (B, T, A), ``first`` (B, T),
        from the zero state; where ``first`` is set the state and the previous action are zeroed first.
        With ``context`` = c, only the first c steps see their observation: the rest are predicted open
        loop, ẑ_t from the prior (post = prior there). ``sample``: z sampled, else the distributions'
        modes. Returns h, z, prior and post stacked to (B, T, ·)."""
        h, z = self.initial(embed.shape[0])
        out = {k: [] for k in ("h", "z", "prior", "post")}
        for t in range(embed.shape[1]):
            keep = (1.0 - first[:, t]).unsqueeze(-1)
            h, z, action = h * keep, z * keep, prev_action[:, t] * keep
            if context is None or t < context:
                h, z, prior, post = self.obs_step(h, z, action, embed[:, t], sample)
            else:
                h, prior = self.img_step(h, z, action)
                z, post = self.latent.sample(prior) if sample else self.latent.mode(prior), prior
            for key, value in zip(out, (h, z, prior, post)):
                out[key].append(value)
        return {k: torch.stack(v, 1) for k, v in out.items()}


def rssm_step(rssm: RSSM, h: torch.Tensor, z: torch.Tensor, action: torch.Tensor, embed: torch.Tensor) -> tuple[
        torch.Tensor, torch.Tensor, torch.Tensor]:
    """One RSSM step, before z_t is drawn: the sequence model h_t = GRU(img_in(cat(z_{t−1}, a_{t−1})),
    h_{t−1}), the prior's statistics prior_net(h_t) (from h_t alone: what imagination runs on) and the
    posterior's post_net(cat(h_t, e_t)) (h_t and the observation's embedding). Returns (h_t, prior_t, post_t)."""
    h, prior = rssm.img_step(h, z, action)
    return h, prior, rssm.post_net(torch.cat([h, embed], -1))


class WorldModel(nn.Module):
    """Encoder, `RSSM`, decoder, reward and continue heads, and `loss` (module docstring)."""

    def __init__(self, obs_dim: int, act_dim: int, deter: int, stoch: int, classes: int, hidden: int):
        super().__init__()
        self.encoder = nn.Sequential(dense(obs_dim, hidden), dense(hidden, hidden))
        self.rssm = RSSM(hidden, act_dim, deter, stoch, classes, hidden)
        feat = self.rssm.feat_size
        self.decoder = mlp_head(feat, hidden, 2, obs_dim)
        self.reward = mlp_head(feat, hidden, 2, 1)
        self.cont = mlp_head(feat, hidden, 2, 1)

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        """e_t = enc_φ(symlog o_t)."""
        return self.encoder(symlog(obs))

    def predicted_reward(self, feat: torch.Tensor) -> torch.Tensor:
        """E[r | s] in the env's units: symexp of the reward head."""
        return symexp(self.reward(feat).squeeze(-1))

    def continue_prob(self, feat: torch.Tensor) -> torch.Tensor:
        """p(c = 1 | s): the probability that the episode goes on from s."""
        return torch.sigmoid(self.cont(feat).squeeze(-1))

    def loss(self, batch: dict, kl_balance: float, free_nats: float, kl_scale: float) -> tuple[torch.Tensor, dict, dict]:
        """L(φ) of the module docstring on a batch of sequences (`SequenceReplay.sample` keys: obs,
        prev_action, reward, first, terminal, each (B, T, ·)). Returns (loss, its parts as floats,
        the posterior states h and z, (B, T, ·), to start imagination from)."""
        states = self.rssm.observe(self.embed(batch["obs"]), batch["prev_action"], batch["first"])
        feat = torch.cat([states["h"], states["z"]], -1)
        loss_obs = (self.decoder(feat) - symlog(batch["obs"])).pow(2).sum(-1).mean()
        loss_reward = (self.reward(feat).squeeze(-1) - symlog(batch["reward"])).pow(2).mean()
        loss_cont = F.binary_cross_entropy_with_logits(self.cont(feat).squeeze(-1), 1.0 - batch["terminal"])
        loss_kl, kl = kl_loss(self.rssm.latent, states["post"], states["prior"], kl_balance, free_nats)
        loss = loss_obs + loss_reward + loss_cont + kl_scale * loss_kl
        parts = {"loss_model": loss.item(), "loss_obs": loss_obs.item(), "loss_reward": loss_reward.item(),
                 "loss_cont": loss_cont.item(), "kl": kl.item()}
        return loss, parts, {"h": states["h"], "z": states["z"]}

    def open_loop(self, batch: dict, context: int) -> dict[str, torch.Tensor]:
        """What the model foresees (`loss`'s batch keys): the first ``context`` steps filtered, the
        rest imagined from the recorded actions alone, every state its distribution's mode. Returns
        the decoded observations symexp(dec(s_t)), the rewards E[r | s_t] and continue probabilities,
        each (B, T, ·): beside ``batch["obs"]`` and ``batch["reward"]``, the imagined-against-real lidar."""
        with torch.no_grad():
            states = self.rssm.observe(self.embed(batch["obs"]), batch["prev_action"], batch["first"], context,
                                       sample=False)
            feat = torch.cat([states["h"], states["z"]], -1)
            return {"obs": symexp(self.decoder(feat)), "reward": self.predicted_reward(feat),
                    "continue": self.continue_prob(feat)}

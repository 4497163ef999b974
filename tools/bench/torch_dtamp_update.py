"""One DTAMP update in plain PyTorch at the shapes of our configs, timed on this CPU.

Our own re-implementation of the update described in ../shared/docs/dtamp-reference.md §1.1, §2.1–2.7
and §3 (not the authors' code): the actor's and the critic's private perception CNNs (spatial
softmax, L2-normalised), the two goal encoders forming the milestone g_k = [g^a; g^c], the LayerNorm
actor, the critic ensemble (logits) with in-batch nearest hard negatives, the image decoder, the
temporal U-Net's ε-prediction loss with endpoint inpainting, one Adam step over everything. Like the
first `dtamp.warmup_updates` updates (and like `dtamp bench nn`, which times update 0), the actor loss is
behaviour cloning only; `--q-term` adds the adaptive-λ Q term through a frozen copy of the critic.
Each perception runs once per frame (reference §3 notes a port may cache the embeddings; ours does).
It exists to measure what PyTorch itself needs for exactly the work `dtamp bench nn` times
(synthetic batch, no data loading), at equal configuration on the same machine.

    .native/venv/bin/python tools/bench/torch_dtamp_update.py --image 128 --threads 2   # paper.toml

With `--augment`, every update first augments a uint8 batch of B × H frames as the reference's loop
does (§4.5: one shift and one colour jitter per time slot, shared by the batch; torchvision on the main
thread), and the decoder's target is the unaugmented batch. It needs torchvision.
"""

import argparse
import copy
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from torch_ddpm_plan import Unet, cosine_betas  # noqa: E402  (the same U-Net and schedule)
from torch_lmp_update import SpatialSoftmax, mean_ms, reference_augment  # noqa: E402


def ints(s):
    return [int(v) for v in s.split(",")]


def perception(a):
    layers, c, size = [], 3, a.image
    for o, k, s in zip(ints(a.channels), ints(a.kernels), ints(a.strides)):
        layers += [nn.Conv2d(c, o, k, s), nn.ReLU()]
        c, size = o, (size - k) // s + 1
    return nn.Sequential(*layers, SpatialSoftmax(), nn.Linear(2 * c, a.hidden), nn.ReLU(),
                         nn.Linear(a.hidden, a.hidden), nn.ReLU(), nn.Linear(a.hidden, 32))


def mlp(d_in, hidden, d_out, layer_norm=False):
    layers, d = [], d_in
    for h in hidden:
        layers += [nn.Linear(d, h)] + ([nn.LayerNorm(h)] if layer_norm else []) + [nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, d_out))


def embed(net, x):
    """Per-frame unit-norm embedding of (B, T, 3, S, S) frames: (B, T, 32)."""
    b, t = x.shape[:2]
    return F.normalize(net(x.flatten(0, 1)), dim=-1).view(b, t, -1)


class Decoder(nn.Module):
    """g (…, 64) → Linear → fc × 1 × 1 → transposed convs (ReLU between, tanh last)."""

    def __init__(self, a):
        super().__init__()
        self.fc = nn.Linear(a.goal_dim, a.dec_fc)
        layers, c = [], a.dec_fc
        chans = ints(a.dec_channels)
        for n, (o, k, s) in enumerate(zip(chans, ints(a.dec_kernels), ints(a.dec_strides))):
            layers += [nn.ConvTranspose2d(c, o, k, s), nn.Tanh() if n + 1 == len(chans) else nn.ReLU()]
            c = o
        self.convs = nn.Sequential(*layers)

    def forward(self, g):
        return self.convs(self.fc(g)[:, :, None, None])


class Dtamp(nn.Module):
    def __init__(self, a):
        super().__init__()
        self.a = a
        half, hidden = 32, [a.hidden] * 2
        self.perc_a, self.perc_c = perception(a), perception(a)
        self.enc_a, self.enc_c = mlp(half, hidden, half), mlp(half, hidden, half)
        self.actor = mlp(2 * half, hidden, a.act_dim, layer_norm=True)
        self.critics = nn.ModuleList(mlp(2 * half + a.act_dim, hidden, 1, layer_norm=True) for _ in range(4))
        self.decoder = Decoder(a)
        self.unet = Unet(a.goal_dim, a.dim, ints(a.mults))
        betas = cosine_betas(a.steps)
        self.register_buffer("alphas_cumprod", torch.cumprod(1 - betas, 0), persistent=False)

    def q(self, critics, s, act, g):
        x = torch.cat([s, act, g], -1)
        return torch.cat([h(x) for h in critics], -1)

    def diffusion_loss(self, g):
        b, h, _ = g.shape
        n = torch.randint(0, self.a.steps, (b,))
        ac = self.alphas_cumprod[n][:, None, None]
        eps = torch.randn_like(g)
        eps[:, 0], eps[:, -1] = 0, 0
        x = ac.sqrt() * g + (1 - ac).sqrt() * eps
        x = torch.cat([g[:, :1], x[:, 1:-1], g[:, -1:]], 1)
        pred = self.unet(x, n.float())
        pred = torch.cat([torch.zeros_like(pred[:, :1]), pred[:, 1:-1], torch.zeros_like(pred[:, :1])], 1)
        return F.mse_loss(pred, eps)

    def loss(self, obs, target, skills):
        b, h = obs.shape[:2]
        k = h - 1
        emb_a, emb_c = embed(self.perc_a, obs), embed(self.perc_c, obs)
        ga, gc = F.normalize(self.enc_a(emb_a), dim=-1), F.normalize(self.enc_c(emb_c), dim=-1)
        s_a, s_c, act = emb_a[:, :k], emb_c[:, :k], skills[:, :k]

        # In-batch nearest hard negatives: the closest critic code of any other sequence (§3).
        flat = gc.reshape(b * h, -1)
        d2 = torch.cdist(flat.detach(), flat.detach()).pow(2).view(b, h, b, h)
        same = torch.eye(b, dtype=torch.bool)[:, None, :, None].expand(b, h, b, h)
        nearest = d2.masked_fill(same, float("inf")).view(b, h, b * h).argmin(-1)
        neg = flat[nearest.view(-1)].view(b, h, -1)[:, 1:]
        q_pos, q_neg = self.q(self.critics, s_c, act, gc[:, 1:]), self.q(self.critics, s_c, act, neg)
        critic = F.binary_cross_entropy_with_logits(q_pos, torch.ones_like(q_pos)) + \
            F.binary_cross_entropy_with_logits(q_neg, torch.zeros_like(q_neg))

        pi = torch.tanh(self.actor(torch.cat([s_a, ga[:, 1:]], -1)))
        actor = F.mse_loss(pi, act)
        if self.a.q_term:
            frozen = copy.deepcopy(self.critics).requires_grad_(False)
            qv = self.q(frozen, s_c.detach(), pi, gc[:, 1:].detach()).min(-1).values
            actor = actor - self.a.rl_coeff * qv.mean() / qv.abs().mean().detach()

        g = torch.cat([ga, gc], -1)
        diffusion = self.diffusion_loss(g)
        rec = self.decoder(g.reshape(b * h, -1))
        decoder = F.mse_loss(rec, target.reshape(rec.shape))
        return actor + critic + 0.001 * diffusion + 50.0 * decoder


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--image", type=int, default=128)
    ap.add_argument("--channels", default="32,64,64", help="perception conv channels")
    ap.add_argument("--kernels", default="8,4,3")
    ap.add_argument("--strides", default="4,2,1")
    ap.add_argument("--hidden", type=int, default=512, help="perception, goal-encoder, actor and critic width")
    ap.add_argument("--goal-dim", type=int, default=64, help="milestone size D")
    ap.add_argument("--act-dim", type=int, default=16, help="the LMP skill z")
    ap.add_argument("--dec-fc", type=int, default=1024)
    ap.add_argument("--dec-channels", default="128,64,32,16,3")
    ap.add_argument("--dec-kernels", default="5,5,6,6,2")
    ap.add_argument("--dec-strides", default="2,2,2,2,2")
    ap.add_argument("--dim", type=int, default=128, help="U-Net dim")
    ap.add_argument("--mults", default="1,2,4,8")
    ap.add_argument("--steps", type=int, default=300, help="diffusion steps N")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--rl-coeff", type=float, default=0.05)
    ap.add_argument("--q-term", action="store_true", help="the post-warm-up actor loss (BC + adaptive-λ Q)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--augment", action="store_true", help="augment a uint8 batch before every update (§4.5)")
    a = ap.parse_args()
    if 2 * 32 != a.goal_dim:
        raise SystemExit(f"--goal-dim {a.goal_dim}: the milestone is two 32-d halves (64)")
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Dtamp(a)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    shape = (a.batch, a.horizon, 3, a.image, a.image)
    obs = torch.randn(shape).clamp(-1, 1)
    raw = torch.randint(0, 256, shape, dtype=torch.uint8)
    augment = reference_augment(max(1, round(6 * a.image / 128))) if a.augment else None
    skills = torch.randn(a.batch, a.horizon, a.act_dim).tanh()

    def step():
        o, target = obs, obs
        if augment:
            o, target = augment(raw), raw.float() * (2 / 255) - 1
        opt.zero_grad()
        model.loss(o, target, skills).backward()
        opt.step()

    ms = mean_ms(step, a.updates)
    n = sum(p.numel() for p in model.parameters())
    print(f"PyTorch {torch.__version__} DTAMP update: {ms:.1f} ms (batch {a.batch}×{a.horizon}, {a.image} px, "
          f"U-Net dim {a.dim}, {a.threads} threads, {n} parameters"
          f"{', reference augmentation included' if a.augment else ''}"
          f"{', Q term' if a.q_term else ', BC-only actor (warm-up)'})")


if __name__ == "__main__":
    main()

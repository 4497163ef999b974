"""DDPM-N planning with the temporal U-Net in plain PyTorch, timed on this CPU.

Our own re-implementation of the planner described in ../shared/docs/dtamp-reference.md §2.6–2.7
(not the authors' code): the Diffuser-style temporal U-Net (dim, dim_mults, kernel 5, GroupNorm 8,
Mish) and the code's reverse process (cosine schedule, ε-prediction, posterior mean and variance,
noise temperature 0.5, endpoints g_0 and g_goal inpainted every step), batch 1. It exists to time
the work that `dtamp bench nn`'s "plan DDPM-300" row does, at equal configuration on the same
machine. `--dim 128` must report the reference's 63 129 664 U-Net parameters.

    .native/venv/bin/python tools/bench/torch_ddpm_plan.py --dim 32 --threads 2
"""

import argparse
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Block(nn.Module):
    def __init__(self, i, o, k):
        super().__init__()
        self.conv, self.norm = nn.Conv1d(i, o, k, padding=k // 2), nn.GroupNorm(8, o)

    def forward(self, x):
        return F.mish(self.norm(self.conv(x)))


class Res(nn.Module):
    def __init__(self, i, o, embed, k):
        super().__init__()
        self.b1, self.b2, self.time = Block(i, o, k), Block(o, o, k), nn.Linear(embed, o)
        self.res = nn.Conv1d(i, o, 1) if i != o else nn.Identity()

    def forward(self, x, t):
        return self.b2(self.b1(x) + self.time(F.mish(t))[:, :, None]) + self.res(x)


class Unet(nn.Module):
    def __init__(self, c, dim, mults, k=5):
        super().__init__()
        self.dim = dim
        dims = [c] + [dim * m for m in mults]
        io = list(zip(dims[:-1], dims[1:]))
        self.time = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))
        self.downs = nn.ModuleList()
        for n, (i, o) in enumerate(io):
            last = n + 1 == len(io)
            self.downs.append(nn.ModuleList([Res(i, o, dim, k), Res(o, o, dim, k),
                                             nn.Identity() if last else nn.Conv1d(o, o, 3, 2, 1)]))
        self.mid1, self.mid2 = Res(dims[-1], dims[-1], dim, k), Res(dims[-1], dims[-1], dim, k)
        self.ups = nn.ModuleList(nn.ModuleList([Res(2 * o, i, dim, k), Res(i, i, dim, k), nn.ConvTranspose1d(i, i, 4, 2, 1)])
                                 for i, o in reversed(io[1:]))
        self.final = nn.Sequential(Block(dim, dim, k), nn.Conv1d(dim, c, 1))

    def forward(self, x, n):
        half = self.dim // 2
        f = torch.exp(-torch.arange(half) * math.log(10000) / (half - 1))
        a = n[:, None] * f[None]
        t = self.time(torch.cat([a.sin(), a.cos()], -1))
        h, skips = x.transpose(1, 2), []
        for r1, r2, down in self.downs:
            h = r2(r1(h, t), t)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, t), t)
        for r1, r2, up in self.ups:
            h = up(r2(r1(torch.cat([h, skips.pop()], 1), t), t))
        return self.final(h).transpose(1, 2)


def cosine_betas(n, s=0.008):
    x = torch.linspace(0, n, n + 1, dtype=torch.float64)
    ac = torch.cos(((x / n) + s) / (1 + s) * math.pi * 0.5) ** 2
    ac = ac / ac[0]
    return torch.clip(1 - ac[1:] / ac[:-1], 0, 0.999).float()


@torch.no_grad()
def plan(model, g0, gg, steps, horizon):
    betas = cosine_betas(steps)
    alphas = 1 - betas
    ac = torch.cumprod(alphas, 0)
    ac_prev = torch.cat([torch.ones(1), ac[:-1]])
    var = betas * (1 - ac_prev) / (1 - ac)
    log_var = torch.log(torch.clamp(var, min=1e-20))
    c0, ct = betas * ac_prev.sqrt() / (1 - ac), (1 - ac_prev) * alphas.sqrt() / (1 - ac)
    x = 0.5 * torch.randn(1, horizon, g0.shape[-1])
    for i in reversed(range(steps)):
        x[:, 0], x[:, -1] = g0, gg
        eps = model(x, torch.full((1,), float(i)))
        x0 = (x - (1 - ac[i]).sqrt() * eps) / ac[i].sqrt()
        mean = c0[i] * x0 + ct[i] * x
        noise = 0.5 * torch.randn_like(x) if i > 0 else torch.zeros_like(x)
        x = mean + (0.5 * log_var[i]).exp() * noise
    x[:, 0], x[:, -1] = g0, gg
    return x


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dim", type=int, default=32)
    ap.add_argument("--mults", type=str, default="1,2,4")
    ap.add_argument("--goal-dim", type=int, default=64, help="milestone size D (the U-Net's channels)")
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--plans", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Unet(a.goal_dim, a.dim, [int(m) for m in a.mults.split(",")]).eval()
    g0, gg = torch.randn(a.goal_dim), torch.randn(a.goal_dim)
    plan(model, g0, gg, 2, a.horizon)
    t0 = time.perf_counter()
    for _ in range(a.plans):
        plan(model, g0, gg, a.steps, a.horizon)
    ms = (time.perf_counter() - t0) * 1e3 / a.plans
    n = sum(p.numel() for p in model.parameters())
    print(f"PyTorch {torch.__version__} DDPM-{a.steps} plan: {ms:.1f} ms (U-Net dim {a.dim}, {n} parameters, "
          f"{a.threads} threads)")


if __name__ == "__main__":
    main()

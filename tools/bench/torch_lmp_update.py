"""One Play-LMP update in plain PyTorch at the shapes of our configs, timed on this CPU.

Our own re-implementation of the update described in ../shared/docs/dtamp-reference.md §2.8 (not
the authors' code): three private perception CNNs, the stacked bidirectional recognition GRU, the
proposal prior, the GRU skill decoder with a discretised-logistic-mixture head and a Bernoulli
gripper, balanced KL, one Adam step with gradient-norm clipping. It exists to measure what
PyTorch itself needs for exactly the work `dtamp bench nn` times (synthetic batch, no data
loading), so the two can be compared at equal configuration on the same machine.

    .native/venv/bin/python tools/bench/torch_lmp_update.py --layers 4 --threads 2

With `--augment`, every update first augments a uint8 batch the way the reference's training loop
does (dtamp-reference.md §4.5, torchvision on the main thread, before the update): per time slot one
integer shift (nearest affine, zero fill) and one ColorJitter(brightness 0.1, contrast 0.1, hue 0.02)
shared by the batch, one draw for the goals, then x ↦ 2x/255 − 1. This is the "data included" time
(file reading still excluded). It needs torchvision (`pip install torchvision==0.24.0` in the venv).
"""

import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class SpatialSoftmax(nn.Module):
    def forward(self, x):
        b, c, h, w = x.shape
        p = F.softmax(x.reshape(b, c, h * w), -1).reshape(b, c, h, w)
        gy = torch.linspace(-1, 1, h).view(1, 1, h, 1)
        gx = torch.linspace(-1, 1, w).view(1, 1, 1, w)
        return torch.stack([(p * gy).sum((2, 3)), (p * gx).sum((2, 3))], -1).reshape(b, 2 * c)


def perception(hidden=256, out=32):
    return nn.Sequential(
        nn.Conv2d(3, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(), nn.Conv2d(64, 64, 3, 1), nn.ReLU(),
        SpatialSoftmax(), nn.Linear(128, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, out))


def embed(net, x):
    b, t = x.shape[:2]
    return F.normalize(net(x.flatten(0, 1)), dim=-1).view(b, t, -1)


def mlp(d_in, hidden, d_out):
    layers, d = [], d_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, d_out))


class Lmp(nn.Module):
    def __init__(self, a):
        super().__init__()
        e, h, z = 32, a.hidden, 16
        self.rec_perc, self.prop_perc, self.dec_perc = perception(), perception(), perception()
        self.rec_gru = nn.GRU(e + 7, h, a.layers, batch_first=True, bidirectional=True)
        self.rec_head = nn.Linear(2 * h, 2 * z)
        self.goal_enc = mlp(e, [256, 256], e)
        self.prop = mlp(2 * e, [256] * 3, 2 * z)
        self.dec_gru = nn.GRU(e + z, a.dec_hidden, 2, batch_first=True)
        self.means, self.log_scales, self.logits = (nn.Linear(a.dec_hidden, 6 * 10) for _ in range(3))
        self.grip = nn.Linear(a.dec_hidden, 1)

    def loss(self, obs, actions, goal):
        b, t = obs.shape[:2]
        out, _ = self.rec_gru(torch.cat([embed(self.rec_perc, obs), actions], -1))
        h = out.shape[-1] // 2
        q = self.rec_head(torch.cat([out[:, -1, :h], out[:, 0, h:]], -1))
        e0 = embed(self.prop_perc, obs[:, :1])[:, 0]
        eg = F.normalize(self.goal_enc(embed(self.prop_perc, goal)[:, 0]), dim=-1)
        p = self.prop(torch.cat([e0, eg], -1))
        (qm, qs), (pm, ps) = (x.chunk(2, -1) for x in (q, p))
        qs, ps = qs.clamp(-20, 2), ps.clamp(-20, 2)
        zs = torch.tanh(qm + qs.exp() * torch.randn_like(qm))
        dh, _ = self.dec_gru(torch.cat([embed(self.dec_perc, obs), zs[:, None].expand(b, t, -1)], -1))
        shape = (b, t, 6, 10)
        mu, log_s, logit = self.means(dh).view(shape), self.log_scales(dh).view(shape), self.logits(dh).view(shape)
        y = actions[..., :6, None]
        log_s = log_s.clamp(min=-7.0)
        inv_s, c, w = torch.exp(-log_s), y - mu, 1.0 / 9
        plus, minus, mid = (c + w) * inv_s, (c - w) * inv_s, c * inv_s
        cdf_delta = torch.sigmoid(plus) - torch.sigmoid(minus)
        inner = torch.where(cdf_delta > 1e-5, cdf_delta.clamp(min=1e-12).log(),
                            mid - log_s - 2 * F.softplus(mid) - torch.log(torch.tensor(4.5)))
        lp = torch.where(y < -0.999, plus - F.softplus(plus), torch.where(y > 0.999, -F.softplus(minus), inner))
        lp_eef = torch.logsumexp(lp + F.log_softmax(logit, -1), -1).mean(-1)
        g = (actions[..., 6:] == 1).float()
        gl = self.grip(dh)
        lp_grip = (g * F.logsigmoid(gl) + (1 - g) * F.logsigmoid(-gl)).squeeze(-1)
        nll = -(lp_eef + lp_grip).mean()

        def kl(m1, s1, m2, s2):
            return (s2 - s1 + 0.5 * ((2 * (s1 - s2)).exp() + (m1 - m2) ** 2 / (2 * s2).exp()) - 0.5).mean()

        kl_bal = 0.2 * kl(qm, qs, pm.detach(), ps.detach()) + 0.8 * kl(qm.detach(), qs.detach(), pm, ps)
        return nll + 0.001 * kl_bal


def reference_augment(max_shift):
    """The reference's augmentation as a function of a uint8 batch (B, T, 3, S, S) or (B, 3, S, S),
    returning it in [-1, 1]."""
    try:
        import torchvision.transforms as T
        import torchvision.transforms.functional as TF
    except ImportError:
        raise SystemExit("--augment needs torchvision: <venv>/bin/pip install torchvision==0.24.0")

    jitter = T.ColorJitter(brightness=0.1, contrast=0.1, hue=0.02)

    def one_draw(x):
        t = [int(v) for v in torch.randint(-max_shift, max_shift + 1, (2,))]
        x = TF.affine(x, angle=0.0, translate=t, scale=1.0, shear=[0.0], interpolation=T.InterpolationMode.NEAREST,
                      fill=0)
        return jitter(x)

    def augment(frames):
        if frames.dim() == 5:
            out = torch.stack([one_draw(frames[:, i]) for i in range(frames.shape[1])], 1)
        else:
            out = one_draw(frames)
        return out.float() * (2 / 255) - 1

    return augment


def mean_ms(step, n):
    """Mean wall-clock ms of `step()` over n calls after one untimed warm-up call."""
    step()
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return (time.perf_counter() - t0) * 1e3 / n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--layers", type=int, default=4, help="recognition GRU layers (reference: 4)")
    ap.add_argument("--hidden", type=int, default=256, help="recognition GRU width")
    ap.add_argument("--dec-hidden", type=int, default=256, help="skill decoder GRU width")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--window", type=int, default=16)
    ap.add_argument("--image", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--updates", type=int, default=5)
    ap.add_argument("--augment", action="store_true", help="augment a uint8 batch before every update (§4.5)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Lmp(a)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    obs = torch.randn(a.batch, a.window, 3, a.image, a.image).clamp(-1, 1)
    goal = torch.randn(a.batch, 1, 3, a.image, a.image).clamp(-1, 1)
    raw_obs = torch.randint(0, 256, obs.shape, dtype=torch.uint8)
    raw_goal = torch.randint(0, 256, (a.batch, 3, a.image, a.image), dtype=torch.uint8)
    augment = reference_augment(max(1, round(6 * a.image / 128))) if a.augment else None
    actions = torch.randn(a.batch, a.window, 7).tanh()
    actions[..., 6] = actions[..., 6].sign()

    def step():
        o, g = obs, goal
        if augment:
            o, g = augment(raw_obs), augment(raw_goal)[:, None]
        opt.zero_grad()
        model.loss(o, actions, g).backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    ms = mean_ms(step, a.updates)
    n = sum(p.numel() for p in model.parameters())
    print(f"PyTorch {torch.__version__} LMP update: {ms:.1f} ms (recognition {a.layers} layers × {a.hidden}, "
          f"decoder {a.dec_hidden}, batch {a.batch}×{a.window}, {a.image} px, {a.threads} threads, {n} parameters"
          f"{', reference augmentation included' if a.augment else ''})")


if __name__ == "__main__":
    main()

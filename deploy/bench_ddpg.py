#!/usr/bin/env python3
"""The DDPG update of erher's learner written in PyTorch, for `erher-learner bench`'s ratio.

Same networks (3 x 256 ReLU, tanh output), same losses, Adam 1e-3, target under no_grad, polyak
0.95 every 40 updates, batch 256 of random normalized inputs. Prints one JSON line:
{"threads": T, "updates_per_sec": X}.
"""
import argparse, json, time

import torch
import torch.nn as nn


def mlp(n_in, n_out, hidden=256, layers=3):
    mods, d = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--updates", type=int, default=200)
    ap.add_argument("--obs", type=int, default=10)
    ap.add_argument("--goal", type=int, default=3)
    ap.add_argument("--act", type=int, default=4)
    ap.add_argument("--batch", type=int, default=256)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    n_in = a.obs + a.goal
    actor, critic = mlp(n_in, a.act), mlp(n_in + a.act, 1)
    actor_t, critic_t = mlp(n_in, a.act), mlp(n_in + a.act, 1)
    actor_t.load_state_dict(actor.state_dict()); critic_t.load_state_dict(critic.state_dict())
    opt_a = torch.optim.Adam(actor.parameters(), lr=1e-3)
    opt_c = torch.optim.Adam(critic.parameters(), lr=1e-3)
    gamma, clip_return = 0.98, 50.0

    def update():
        x = torch.randn(a.batch, n_in).clamp(-5, 5)
        x2 = torch.randn(a.batch, n_in).clamp(-5, 5)
        u = torch.rand(a.batch, a.act) * 2 - 1
        r = -(torch.rand(a.batch, 1) > 0.2).float()
        with torch.no_grad():
            a2 = torch.tanh(actor_t(x2))
            y = (r + gamma * critic_t(torch.cat([x2, a2], 1))).clamp(-clip_return, 0)
        q = critic(torch.cat([x, u], 1))
        lc = ((y - q) ** 2).mean()
        pi = torch.tanh(actor(x))
        la = -critic(torch.cat([x, pi], 1)).mean() + (pi ** 2).mean()
        # Both gradients before either network moves (as the Rust learner and baselines do).
        gc = torch.autograd.grad(lc, list(critic.parameters()))
        ga = torch.autograd.grad(la, list(actor.parameters()))
        for p, g in zip(critic.parameters(), gc):
            p.grad = g
        for p, g in zip(actor.parameters(), ga):
            p.grad = g
        opt_c.step()
        opt_a.step()

    for _ in range(20):
        update()
    t0 = time.perf_counter()
    for i in range(a.updates):
        update()
        if (i + 1) % 40 == 0:
            with torch.no_grad():
                for t, m in ((actor_t, actor), (critic_t, critic)):
                    for pt, pm in zip(t.parameters(), m.parameters()):
                        pt.mul_(0.95).add_(pm, alpha=0.05)
    dt = time.perf_counter() - t0
    print(json.dumps({"threads": a.threads, "updates_per_sec": a.updates / dt}))


if __name__ == "__main__":
    main()

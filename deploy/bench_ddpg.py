#!/usr/bin/env python3
"""The DDPG update of erher's learner written in PyTorch eager, for `erher-learner bench`'s ratio.

Same networks (L x H ReLU, tanh output), same losses, both gradients taken before either network
moves, Adam 1e-3 (foreach), polyak 0.95 every 40 updates (foreach lerp), a fixed batch of random
normalized inputs. `--precision bf16` runs the forward passes under CPU autocast to bfloat16
(what a PyTorch user would write; matmuls on AMX where the CPU has it), fp32 losses.
Prints one JSON line: {"threads": T, "batch": B, "precision": P, "updates_per_sec": X}.
"""
import argparse, contextlib, json, time

import torch
import torch.nn as nn


def mlp(n_in, n_out, hidden, layers):
    mods, d = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--obs", type=int, default=25)
    ap.add_argument("--goal", type=int, default=3)
    ap.add_argument("--act", type=int, default=4)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    n_in, B = a.obs + a.goal, a.batch
    actor, critic = mlp(n_in, a.act, a.hidden, a.layers), mlp(n_in + a.act, 1, a.hidden, a.layers)
    actor_t, critic_t = mlp(n_in, a.act, a.hidden, a.layers), mlp(n_in + a.act, 1, a.hidden, a.layers)
    actor_t.load_state_dict(actor.state_dict()); critic_t.load_state_dict(critic.state_dict())
    for p in list(actor_t.parameters()) + list(critic_t.parameters()):
        p.requires_grad_(False)
    opt_a = torch.optim.Adam(actor.parameters(), lr=1e-3, foreach=True)
    opt_c = torch.optim.Adam(critic.parameters(), lr=1e-3, foreach=True)
    tgt = list(actor_t.parameters()) + list(critic_t.parameters())
    src = list(actor.parameters()) + list(critic.parameters())
    gamma, clip_return = 0.98, 50.0
    x, x2 = torch.randn(B, n_in).clamp(-5, 5), torch.randn(B, n_in).clamp(-5, 5)
    u = torch.rand(B, a.act) * 2 - 1
    r = -(torch.rand(B, 1) > 0.2).float()
    ac = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if a.precision == "bf16" else contextlib.nullcontext

    def update():
        with ac():
            with torch.no_grad():
                a2 = torch.tanh(actor_t(x2))
                y = (r + gamma * critic_t(torch.cat([x2, a2], 1)).float()).clamp(-clip_return, 0)
            q = critic(torch.cat([x, u], 1)).float()
            lc = ((y - q) ** 2).mean()
            pi = torch.tanh(actor(x))
            la = -critic(torch.cat([x, pi], 1)).float().mean() + (pi.float() ** 2).mean()
        # Both gradients before either network moves (as the Rust learner and baselines do).
        gc = torch.autograd.grad(lc, list(critic.parameters()))
        ga = torch.autograd.grad(la, list(actor.parameters()))
        for p, g in zip(critic.parameters(), gc):
            p.grad = g
        for p, g in zip(actor.parameters(), ga):
            p.grad = g
        opt_c.step()
        opt_a.step()

    for _ in range(10):
        update()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < a.seconds:
        update()
        n += 1
        if n % 40 == 0:
            with torch.no_grad():
                torch._foreach_lerp_(tgt, src, 0.05)
    dt = time.perf_counter() - t0
    print(json.dumps({"threads": a.threads, "batch": B, "precision": a.precision, "updates_per_sec": n / dt}))


if __name__ == "__main__":
    main()

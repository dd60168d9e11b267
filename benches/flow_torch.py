#!/usr/bin/env python3
"""PyTorch peer of the macfn-flow bench: the same decision and exactly the same
flow-matching update, CPU, float32, torch.set_num_threads(threads).

Not a project dependency. Install into a separate venv (see benches/flow_bench.sh):
    python3 -m venv /tmp/torchvenv
    /tmp/torchvenv/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    # if that index is unreachable: /tmp/torchvenv/bin/pip install torch   (PyPI; CPU used)

Decision: one agent, K candidates uniform in [-1, 1]^2, MLP [o; a] -> 256 -> 256 -> 1,
log F = log softplus(z), softmax sampling (torch.multinomial), inference_mode.
Update: N agents (obs 18, act 2), E = 128 episodes x T = 12 steps, K_hat = 99 uniform
samples + the observed edge (m = 100) per agent and state; parents from the inverse MLP
[o_next; a] -> 256 -> 256 -> 256 -> o (no grad); one flow forward over the inflow and
outflow rows; per state log In = sum_i (logsumexp_k log F + log mu(A) - log m), log Out =
logaddexp(log R, sum_i ...) (t < T), log R (t = T); loss = mean (logaddexp(log eps, log In)
- logaddexp(log eps, log Out))^2, eps = 1; backward; Adam (lr 3e-4) on every flow net.
Prints `RESULT torch.<key> <value>` lines like the Rust bench.
"""
import argparse
import math
import time

import torch
import torch.nn.functional as F

HID = 256
ACT = 2


def mlp(sizes):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers)


def log_softplus(z):
    # Same piecewise form as macfn-flow: z below -15, log(softplus(z)) elsewhere.
    return torch.where(z < -15.0, z, torch.log(F.softplus(z)))


def quantile(v, q):
    v = sorted(v)
    return v[round((len(v) - 1) * q)]


def decision(obs_dim, k, iters):
    torch.manual_seed(1)
    net = mlp([obs_dim + ACT, HID, HID, 1])
    obs = torch.rand(obs_dim) * 2 - 1
    times = []
    with torch.inference_mode():
        for it in range(iters + 20):
            t = time.perf_counter()
            cand = torch.rand(k, ACT) * 2 - 1
            x = torch.cat([obs.expand(k, obs_dim), cand], dim=1)
            logf = log_softplus(net(x).squeeze(1))
            idx = torch.multinomial(torch.softmax(logf, 0), 1)
            a = cand[idx]
            if it >= 20:
                times.append(time.perf_counter() - t)
    return quantile(times, 0.5), quantile(times, 0.99)


def training(n_agents, k_hat, reps, obs_dim=18, episodes=128, t_len=12):
    torch.manual_seed(3)
    flows = [mlp([obs_dim + ACT, HID, HID, 1]) for _ in range(n_agents)]
    invs = [mlp([obs_dim + ACT, HID, HID, HID, obs_dim]) for _ in range(n_agents)]
    opt = torch.optim.Adam([p for f in flows for p in f.parameters()], lr=3e-4)
    E, T = episodes, t_len
    obs = [torch.rand(E, T + 1, obs_dim) * 2 - 1 for _ in range(n_agents)]
    acts = [torch.rand(E, T, ACT) * 2 - 1 for _ in range(n_agents)]
    rewards = torch.zeros(E, T)
    rewards[:, -1] = torch.rand(E) * 1.9 + 0.1
    m = k_hat + 1
    scale = math.log(2.0 ** ACT) - math.log(m)
    log_eps = torch.tensor(0.0)  # log(1)

    def update(ph):
        t0 = time.perf_counter()
        rows = []
        with torch.no_grad():
            for i in range(n_agents):
                o = obs[i]
                u_in = torch.rand(E, T, k_hat, ACT) * 2 - 1
                o_next = o[:, 1:, None, :].expand(E, T, k_hat, obs_dim)
                par = invs[i](torch.cat([o_next, u_in], dim=3))
                inflow = torch.cat([torch.cat([par, u_in], dim=3),
                                    torch.cat([o[:, :-1], acts[i]], dim=2)[:, :, None, :]], dim=2)
                u_out = torch.rand(E, T - 1, k_hat, ACT) * 2 - 1
                o_cur = o[:, 1:T, None, :].expand(E, T - 1, k_hat, obs_dim)
                outflow = torch.cat([torch.cat([o_cur, u_out], dim=3),
                                     torch.cat([o[:, 1:T], acts[i][:, 1:T]], dim=2)[:, :, None, :]], dim=2)
                rows.append(torch.cat([inflow.reshape(-1, obs_dim + ACT), outflow.reshape(-1, obs_dim + ACT)]))
        t1 = time.perf_counter()
        log_in = 0.0
        s_out = 0.0
        for i in range(n_agents):
            lf = log_softplus(flows[i](rows[i]).squeeze(1))
            n_in = E * T * m
            log_in = log_in + torch.logsumexp(lf[:n_in].view(E, T, m), dim=2) + scale
            s_out = s_out + torch.logsumexp(lf[n_in:].view(E, T - 1, m), dim=2) + scale
        log_r = torch.log(rewards)
        log_out = torch.cat([torch.logaddexp(log_r[:, :-1], s_out), log_r[:, -1:]], dim=1)
        d = torch.logaddexp(log_eps, log_in) - torch.logaddexp(log_eps, log_out)
        loss = (d * d).mean()
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        for k, v in zip(("sampling+parents", "forward+loss", "backward", "adam"), (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            ph[k] = ph.get(k, 0.0) + v
        return t4 - t0

    update({})
    ph = {}
    times = [update(ph) for _ in range(reps)]
    return quantile(times, 0.5), {k: v / reps for k, v in ph.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scaling", action="store_true", help="also N = 3, 5, 8 and K_hat = 49, 199")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    t = args.threads
    iters = 100 if args.quick else 400
    reps = 2 if args.quick else 4
    print(f"# torch {torch.__version__}, threads {torch.get_num_threads()}")
    a, b = torch.rand(1000, 256), torch.rand(256, 256)
    ts = []
    for it in range(60):
        t0 = time.perf_counter()
        torch.mm(a, b)
        ts.append(time.perf_counter() - t0)
    print(f"RESULT torch.matmul.t{t} {2 * 1000 * 256 * 256 / quantile(ts[10:], 0.5) / 1e9:.3f}")
    for od in (4, 18, 30):
        med, p99 = decision(od, 1000, iters)
        print(f"RESULT torch.decision.o{od}.t{t}.median_ms {med * 1e3:.4f}")
        print(f"RESULT torch.decision.o{od}.t{t}.p99_ms {p99 * 1e3:.4f}")
    for k in (100, 1000, 10000):
        med, _ = decision(18, k, iters // 4 if k > 1000 else iters)
        print(f"RESULT torch.decisionK.k{k}.t{t}.median_ms {med * 1e3:.4f}")
    s, ph = training(2, 99, reps)
    print(f"RESULT torch.train.n2.t{t}.s {s:.4f}")
    for k, v in ph.items():
        print(f"RESULT torch.train.n2.t{t}.phase.{k} {v:.5f}")
    if args.scaling:
        for n in (3, 5, 8):
            s, _ = training(n, 99, 1)
            print(f"RESULT torch.train.n{n}.t{t}.s {s:.4f}")
        for k in (49, 199):
            s, _ = training(2, k, 1)
            print(f"RESULT torch.train.k{k}.t{t}.s {s:.4f}")


if __name__ == "__main__":
    main()

"""Attention cost vs window length: tipcast's ProbSparse, full attention (SDPA), official-style ProbSparse.

    python -m experiments attention_cost            # the table in experiments/attention_cost/README.md
    python -m experiments attention_cost --lengths 48 96 192 --batches 1
    python -m experiments attention_cost --tiny     # two lengths, batch 1, few repeats (the test suite)

One CPU thread, eval mode, no autograd; the inner attention only (q, k, v [B, H, L, E] -> [B, H, L, E]):
the q/k/v/out projections cost the same O(L) for all three and are left out. Times are the median of
repeated calls. The official-style implementation copies Informer2020's ``ProbAttention._prob_QK``: a
per-query random key sample gathered from ``K.unsqueeze(-3).expand(B, H, L_Q, L_K, E)`` into a
[B, H, L_Q, U, E] tensor. It lives here only, for the comparison; it uses the same u and U as ours
(⌈c·ln L⌉, c = 5; the official code uses c·⌈ln L⌉, a few more) so the comparison is like for like.
At the end: the default Informer's batch-1 forward latency (eager), the number the estimator pays per packet.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from tipcast.models.informer import Informer, InformerConfig, ProbAttention, n_sparse

FACTOR = 5.0


def official_style_prob_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, factor: float, gen: torch.Generator
) -> torch.Tensor:
    """Informer2020's encoder ProbSparse (unmasked), with its per-query gather, for comparison only."""
    B, H, L_Q, E = q.shape
    L_K = k.shape[2]
    U, u = n_sparse(factor, L_K), n_sparse(factor, L_Q)
    k_expand = k.unsqueeze(-3).expand(B, H, L_Q, L_K, E)
    index_sample = torch.randint(L_K, (L_Q, U), generator=gen)
    k_sample = k_expand[:, :, torch.arange(L_Q).unsqueeze(1), index_sample, :]  # [B, H, L_Q, U, E]
    qk_sample = (q.unsqueeze(-2) @ k_sample.transpose(-2, -1)).squeeze(-2)  # [B, H, L_Q, U]
    m = qk_sample.amax(-1) - qk_sample.sum(-1) / L_K  # the official measure (divides by L_K)
    m_top = m.topk(u, sorted=False).indices  # [B, H, u]
    b_idx, h_idx = torch.arange(B)[:, None, None], torch.arange(H)[None, :, None]
    q_reduce = q[b_idx, h_idx, m_top, :]  # [B, H, u, E]
    attn = torch.softmax((q_reduce @ k.transpose(-2, -1)) / math.sqrt(E), dim=-1)
    context = v.mean(-2, keepdim=True).expand(B, H, L_Q, E).clone()
    context[b_idx, h_idx, m_top, :] = attn @ v
    return context


# The clock. On a shared machine (here: 2 cores, several engineers) wall time includes the time spent
# waiting for a core, which is noise; with one torch thread, the process's CPU time is the work itself.
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCKS["cpu"]


def median_ms(fn: Callable[[], torch.Tensor], min_repeats: int, min_seconds: float) -> float:
    """Median time of fn() in ms: one warm-up call, then repeats until both minimums are met."""
    fn()
    times: list[float] = []
    while len(times) < min_repeats or (sum(times) < min_seconds and len(times) < 200):
        start = clock()
        fn()
        times.append(clock() - start)
        if times[0] > 1.0 and len(times) >= 3:  # a second per call: three are enough for a median
            break
    return 1e3 * statistics.median(times)


def slope(lengths: list[int], ms: list[float]) -> float:
    """Least-squares slope of log(time) on log(L)."""
    return float(np.polyfit(np.log(lengths), np.log(ms), 1)[0])


def self_check() -> None:
    """Both ProbSparse implementations equal SDPA when every query is active (u = U = L)."""
    g = torch.Generator().manual_seed(0)
    q, k, v = torch.randn(3, 2, 4, 40, 16, generator=g).unbind(0)
    ref = F.scaled_dot_product_attention(q, k, v)
    ours = ProbAttention(factor=1e6).eval()(q, k, v)
    theirs = official_style_prob_attention(q, k, v, 1e6, g)
    assert torch.allclose(ours, ref, atol=1e-5) and torch.allclose(theirs, ref, atol=1e-5)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--lengths", type=int, nargs="+", default=[48, 96, 192, 384, 768, 1536, 3072])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    parser.add_argument("--d-model", type=int, default=64)
    parser.add_argument("--heads", type=int, default=4)
    parser.add_argument("--min-repeats", type=int, default=5)
    parser.add_argument("--min-seconds", type=float, default=0.3)
    parser.add_argument(
        "--gather-max-elems",
        type=float,
        default=1.5e8,
        help="skip the official-style gather when its [B,H,L,U,E] tensor has more elements (memory/time)",
    )
    parser.add_argument(
        "--clock", choices=sorted(CLOCKS), default="cpu", help="process CPU time or wall time"
    )
    parser.add_argument("--tiny", action="store_true", help="L 48 and 96, batch 1, 2 repeats (seconds)")
    args = parser.parse_args(argv)
    if args.tiny:
        args.lengths, args.batches, args.min_repeats, args.min_seconds = [48, 96], [1], 2, 0.0
    global clock
    clock = CLOCKS[args.clock]
    torch.set_num_threads(1)
    torch.manual_seed(0)
    self_check()

    E = args.d_model // args.heads
    ours = ProbAttention(causal=False, factor=FACTOR).eval()
    gen = torch.Generator().manual_seed(0)
    print(
        f"# attention cost, 1 thread, d_model {args.d_model}, {args.heads} heads (E={E}), factor c={FACTOR}"
    )
    how = f"median of >= {args.min_repeats} calls ({args.clock} clock)"
    print(f"# torch {torch.__version__}; {how}; inner attention only (no projections)\n")

    results: dict[tuple[str, int], dict[int, float]] = {}
    rows = []
    for B in args.batches:
        for L in args.lengths:
            q, k, v = torch.randn(3, B, args.heads, L, E).unbind(0)
            U = n_sparse(FACTOR, L)
            row = {"B": B, "L": L, "u": U}
            with torch.no_grad():
                row["prob"] = median_ms(
                    lambda q=q, k=k, v=v: ours(q, k, v), args.min_repeats, args.min_seconds
                )
                row["sdpa"] = median_ms(
                    lambda q=q, k=k, v=v: F.scaled_dot_product_attention(q, k, v),
                    args.min_repeats,
                    args.min_seconds,
                )
                if B * args.heads * L * U * E <= args.gather_max_elems:
                    row["gather"] = median_ms(
                        lambda q=q, k=k, v=v: official_style_prob_attention(q, k, v, FACTOR, gen),
                        args.min_repeats,
                        args.min_seconds,
                    )
            for name in ("prob", "sdpa", "gather"):
                if name in row:
                    results.setdefault((name, B), {})[L] = row[name]
            rows.append(row)
            fmt = {n: f"{row[n]:.3f}" if n in row else "skipped" for n in ("prob", "sdpa", "gather")}
            print(f"B={B:>2} L={L:>5} u=U={U:>2}  prob {fmt['prob']:>9}  sdpa {fmt['sdpa']:>9}  "
                  f"gather {fmt['gather']:>9}  ms", flush=True)  # fmt: skip

    print(
        "\n| B | L | u = U | ProbSparse (ours) ms | full SDPA ms | official-style gather ms | SDPA / ours |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        gather = f"{r['gather']:.3f}" if "gather" in r else "skipped (memory)"
        print(f"| {r['B']} | {r['L']} | {r['u']} | {r['prob']:.3f} | {r['sdpa']:.3f} | {gather} | "
              f"{r['sdpa'] / r['prob']:.2f} |")  # fmt: skip

    print(
        "\nlog-log slope of time vs L (1 = linear, 2 = quadratic; L·ln L has slope 1 + 1/ln L ≈ 1.15 here):"
    )
    for (name, B), by_len in results.items():
        lengths = sorted(by_len)
        big = [L for L in lengths if L >= 384]
        fits = f"all L: {slope(lengths, [by_len[L] for L in lengths]):.2f}"
        if len(big) >= 2:
            fits += f", L >= 384: {slope(big, [by_len[L] for L in big]):.2f}"
        per = ", ".join(f"{by_len[L] * 1e3 / (L * math.log(L)):.2f}" for L in lengths)
        print(f"  {name:>6} B={B:>2}: {fits};  µs per L·ln L: {per}")

    for B in args.batches:
        prob, sdpa = results[("prob", B)], results[("sdpa", B)]
        faster = [L for L in sorted(prob) if all(prob[M] < sdpa[M] for M in sorted(prob) if M >= L)]
        where = f"from L = {faster[0]} on" if faster else "at no tested L"
        print(f"  B={B}: ProbSparse is faster than SDPA {where}")

    # the number the estimator pays per received packet: the default model, batch 1, eager
    x, x_dec = torch.randn(1, 48, 18), torch.randn(1, 48, 18)
    for attention in ("prob", "full"):
        model = Informer(InformerConfig(attention=attention)).eval()
        with torch.no_grad():
            ms = median_ms(lambda model=model: model(x, x_dec), *((3, 0.0) if args.tiny else (50, 1.0)))
        print(
            f"default Informer ({attention}), batch 1, L 48, L_label 16, H 32, eager, 1 thread: {ms:.3f} ms"
        )


if __name__ == "__main__":
    main()

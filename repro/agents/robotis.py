"""The gradient step of the ROBOTIS example the paper builds on, where it differs from
Algorithm 1 (turtlebot3_machine_learning 33064da, ``nodes/turtlebot3_dqn_stage_1``,
``trainModel``):

    for each of the 64 sampled (s, a, r, s', done):
        Y = model.predict(s)                      # the online net, dropout off
        Y[a] = r if done else r + gamma * max(next_net.predict(s'))
        X += [s], Y += [Y]
        if done: X += [s'], Y += [[r] * 5]        # an extra row per terminal transition
    model.fit(X, Y, batch_size=64, epochs=1)      # Keras mse over all outputs; the rows
                                                  # shuffled, one gradient step per 64

``next_net`` is the online net while ``global_step <= 2000`` (``trainModel()`` without
``target``), the target net after. Each element is an ``AgentConfig`` field of its own
(``online_targets_steps``, ``terminal_rows``, ``loss_outputs``, ``fit_steps``), so any one
can be switched off; with all of them off this computes Algorithm 1's loss (not bit for bit
the reference ``repro.agents.update`` path, which is what such a config runs).

S seeds are stacked as everywhere else: rows are padded to a fixed count per seed and
weighted, so a seed's step depends only on its own rows, RNG and parameters. Only the
autograd path implements it. The GRU variant uses our GRU: the paper's Keras GRU is not
known beyond its use.
"""

from __future__ import annotations

import numpy as np
import torch

from repro.agents.update import td_targets


def training_rows(
    q_pred: torch.Tensor,
    action: torch.Tensor,
    reward: torch.Tensor,
    terminal: torch.Tensor,
    y_taken: torch.Tensor,
    loss_outputs: str,
    terminal_rows: bool,
):
    """The rows of one ROBOTIS update in the order ``trainModel`` appends them: per seed,
    each sampled transition's row, followed (with ``terminal_rows``) by its extra row when it
    is terminal; padded to 2B rows (B without terminal rows).

    Returns (source, from_next, Y, W, valid): for each of the S x R rows the index of its
    transition, whether its input is that transition's next window, its targets Y (S, R, A),
    its per-output weights W (S, R, A: 1/A on every output for 'all' and for extra rows, 1 on
    the taken output for 'taken') and whether it is a real row.
    """
    s, b, a = q_pred.shape
    taken = torch.nn.functional.one_hot(action, a).to(q_pred.dtype)
    if loss_outputs == "all":
        y = q_pred * (1 - taken) + y_taken[..., None] * taken
        w = torch.full_like(q_pred, 1.0 / a)
    else:
        y = y_taken[..., None] * taken
        w = taken
    if not terminal_rows:
        source = torch.arange(b).expand(s, b)
        return source, torch.zeros(s, b, dtype=torch.bool), y, w, torch.ones(s, b, dtype=torch.bool)
    is_terminal = terminal.bool().cpu().numpy()
    source = np.zeros((s, 2 * b), np.int64)
    from_next = np.zeros((s, 2 * b), bool)
    valid = np.zeros((s, 2 * b), bool)
    for k in range(s):
        rows = [(j, extra) for j in range(b) for extra in (False, True)[: 1 + is_terminal[k, j]]]
        source[k, : len(rows)] = [j for j, _ in rows]
        from_next[k, : len(rows)] = [extra for _, extra in rows]
        valid[k, : len(rows)] = True
    source, from_next = torch.from_numpy(source), torch.from_numpy(from_next)
    dev = q_pred.device
    src = source.to(dev)[..., None].expand(-1, -1, a)
    extra = from_next.to(dev)[..., None]
    y_rows = torch.where(extra, reward.to(dev).gather(1, src[..., 0])[..., None], y.gather(1, src))
    w_rows = torch.where(extra, torch.full_like(y_rows, 1.0 / a), w.gather(1, src))
    return source, from_next, y_rows.expand(-1, -1, a).contiguous(), w_rows, torch.from_numpy(valid)


def fit_chunks(valid: np.ndarray, batch_size: int, fit_steps: str, rngs, ready) -> list:
    """The gradient steps of one update: a list of (S, C) row indices and their (S, C) mask.

    'keras_fit': each ready seed's real rows in an order from its own RNG (Keras's shuffle),
    split into batches of ``batch_size`` (at most two: a minibatch adds at most B rows);
    'one': all real rows in one step.
    """
    s, r = valid.shape
    if fit_steps == "one":
        return [(np.tile(np.arange(r), (s, 1)), valid.copy())]
    chunks = [(np.zeros((s, batch_size), np.int64), np.zeros((s, batch_size), bool))]
    chunks.append((np.zeros((s, batch_size), np.int64), np.zeros((s, batch_size), bool)))
    for k in range(s):
        if not ready[k]:
            continue
        rows = np.flatnonzero(valid[k])
        rows = rows[rngs[k].permutation(len(rows))]
        for c, part in enumerate((rows[:batch_size], rows[batch_size:])):
            chunks[c][0][k, : len(part)] = part
            chunks[c][1][k, : len(part)] = True
    return chunks if chunks[1][1].any() else chunks[:1]


def robotis_step(agent, obs, action, reward, terminal, next_obs, ready, online_targets):
    """One ROBOTIS update of ``agent`` (a ``DQNAgent``) for the seeds ``ready``; per-seed
    losses (S,), the row-weighted mean over its gradient steps as Keras reports it.

    ``online_targets`` (S,) bool: the seeds whose TD targets use the online net this step.
    """
    cfg, net, dev = agent.config, agent.online, agent.device
    obs_t = torch.from_numpy(obs).to(dev)
    next_t = torch.from_numpy(next_obs).to(dev)
    action_t = torch.from_numpy(action).to(dev)
    reward_t = torch.from_numpy(reward).to(dev)
    terminal_t = torch.from_numpy(terminal).to(dev)
    with torch.no_grad():
        q_pred = net(obs_t)  # Keras predict: dropout off
        use_online = torch.from_numpy(np.asarray(online_targets, bool)).to(dev)[:, None, None]
        next_q = torch.where(use_online, net(next_t), agent.target(next_t)).max(dim=2).values
        y_taken = td_targets(reward_t, terminal_t, next_q, cfg.gamma)
        source, from_next, y, w, valid = training_rows(
            q_pred, action_t, reward_t, terminal_t, y_taken, cfg.loss_outputs, cfg.terminal_rows
        )
    inputs = torch.where(
        from_next.to(dev)[..., None, None],
        torch.gather(next_t, 1, _rows(source, next_t)),
        torch.gather(obs_t, 1, _rows(source, obs_t)),
    )
    ready = np.asarray(ready, bool)
    chunks = fit_chunks(valid.numpy(), cfg.batch_size, cfg.fit_steps, agent.rngs, ready)
    total = np.zeros(len(ready))
    count = np.zeros(len(ready))
    for index, mask in chunks:
        n = mask.sum(axis=1)
        active = ready & (n > 0)
        if not active.any():
            continue
        idx = torch.from_numpy(index).to(dev)
        x = torch.gather(inputs, 1, _rows(idx, inputs))
        yc = torch.gather(y, 1, idx[..., None].expand(-1, -1, y.shape[2]))
        wc = torch.gather(w, 1, idx[..., None].expand(-1, -1, w.shape[2]))
        m = torch.from_numpy(mask).to(dev, torch.float32)
        q = net(x, agent._dropout_masks(index.shape[1], active))
        rows = ((q - yc) ** 2 * wc).sum(dim=2) * m
        per_seed = rows.sum(dim=1) / torch.from_numpy(np.maximum(n, 1)).to(dev, torch.float32)
        agent.optimizer.zero_grad()
        (per_seed * torch.from_numpy(active).to(dev)).sum().backward()
        loss = per_seed.detach().cpu().numpy()
        step = active & np.isfinite(loss)  # never apply a non-finite update
        agent.optimizer.step(None if step.all() else torch.from_numpy(step).to(dev))
        total[active] += loss[active] * n[active]
        count[active] += n[active]
        if not np.isfinite(loss[active]).all():
            ready = ready & np.isfinite(loss)  # the caller stops those seeds
    return np.where(count > 0, total / np.maximum(count, 1), np.nan).astype(np.float32)


def _rows(index: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``index`` (S, R) expanded to gather whole windows of ``x`` (S, B, H, D) along dim 1."""
    return index.to(x.device)[..., None, None].expand(-1, -1, *x.shape[2:])

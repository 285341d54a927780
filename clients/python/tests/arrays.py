"""numpy in and out against a live Pendulum advisor (obs_dim 3, act_dim 1): 1-D arrays are one
state, 2-D ones a batch, lists do as well, and the results are numpy arrays of rows.

    python arrays.py ADDR
"""
import sys

import numpy as np

from checks import outcome, report
from selftransfer_client import AdvisorClient, scale_action

out = {}
with AdvisorClient(sys.argv[1]) as c:
    info = c.info()
    out["info"] = [info.env, info.obs_dim, info.act_dim, list(info.action_low),
                   list(info.action_high), "sampled" in info.methods]
    obs = np.array([0.6, 0.8, -0.3])
    one = c.intersect(obs, np.array([0.2]), np.array([-1.0]), seed=11)
    out["one"] = [list(one.actions.shape), str(one.actions.dtype), len(one.sources),
                  list(one.accepted_index.shape), str(one.accepted_index.dtype)]
    # The same state as a batch of one row, as float32, and as lists: the same answer.
    row = c.intersect(obs[np.newaxis, :].astype(np.float32), [[0.2]], [[-1.0]], seed=11)
    lists = c.intersect([0.6, 0.8, -0.3], [0.2], [-1.0], seed=11)
    out["one_is_a_row"] = bool(np.array_equal(one.actions, row.actions)
                               and np.array_equal(one.actions, lists.actions))
    batch_obs = np.stack([np.array([np.cos(t), np.sin(t), 0.5 * t]) for t in np.linspace(-3, 3, 5)])
    batch = c.intersect(batch_obs, np.zeros((5, 1)), np.full((5, 1), -0.5), seed=3,
                        candidates=512)
    out["batch"] = [list(batch.actions.shape), len(batch.sources), list(batch.examined.shape),
                    bool(np.all(np.abs(batch.actions) <= 1.0))]
    out["methods"] = {m: list(c.intersect(batch_obs, np.zeros((5, 1)), np.zeros((5, 1)),
                                          method=m, seed=1).actions.shape)
                      for m in ["sampled", "gaussian-product", "min", "ppr", "default"]}
    act = c.act(batch_obs, deterministic=True)
    again = c.act(batch_obs, deterministic=True)
    out["act"] = [list(act.actions.shape), list(act.mean.shape), list(act.log_std.shape),
                  bool(np.allclose(act.actions, np.tanh(act.mean), atol=1e-5)),
                  bool(np.array_equal(act.actions, again.actions))]
    out["act_one"] = list(c.act(obs).actions.shape)
    s = c.sample_actions(obs, count=64, seed=5)
    s2 = c.sample_actions(obs[np.newaxis, :], count=64, seed=5)
    out["samples"] = [list(s.actions.shape), bool(np.all(np.abs(s.actions) <= 1.0)),
                      bool(np.array_equal(s.actions, s2.actions)), s.advisor_version]
    out["samples_of_two"] = outcome(lambda: c.sample_actions(batch_obs[:2]))
    out["three_d"] = outcome(lambda: c.intersect(np.zeros((1, 1, 3)), [0.0], [0.0]))
    out["ragged"] = outcome(lambda: c.intersect([[1, 0, 0], [1, 0]], [[0.0]] * 2, [[0.0]] * 2))
    low, high = info.action_low, info.action_high
    out["scaled"] = scale_action(np.array([[-1.0], [0.0], [1.0]]), low, high).ravel().tolist()
report(out)

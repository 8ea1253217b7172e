"""The torch hook: one capture per forward call of the named layer."""

from __future__ import annotations

import numpy as np
import pytest

import aegis_reflex as ar

torch = pytest.importorskip("torch")
from aegis_reflex.torch import tap  # noqa: E402


def gate_episode(d: int, chunk: int = 10) -> ar.Episode:
    rng = np.random.default_rng(0)
    n = 400
    frame = {
        "episode": [f"e{i // 10}" for i in range(n)],
        "fraction": [(i % 10) / 10 + 0.05 for i in range(n)],
        "score": rng.uniform(0.0, 0.4, n),
    }
    thresholds = ar.calibrate(frame)
    features = rng.standard_normal((200, d)).astype(np.float32)
    labels = np.repeat([0, 1], 100)
    features[labels == 1] += 0.5
    probe = ar.fit_probe(
        features,
        labels,
        [f"e{i // 5}" for i in range(200)],
        np.tile(np.linspace(0, 0.3, 5), 40),
        kind="linear",
        epochs=20,
        patience=5,
    )
    return ar.Gate(probe, thresholds, horizon=100, chunk=chunk).episode()


def test_a_hook_on_a_sequential_pushes_one_capture_per_forward() -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 6), torch.nn.Tanh()
    )
    ep = gate_episode(6)
    with tap(net, "2", ep) as hook:
        for _ in range(5):
            net(torch.randn(1, 12, 4))
        assert hook.calls == 5 and ep.captures == 5
        d = ep.decide(0)
    assert ep.captures == 0 and d.step == 0
    net(torch.randn(1, 12, 4))  # removed: nothing more is pushed
    assert hook.calls == 5 and ep.captures == 0


def test_the_hook_reads_the_layer_output_it_was_given() -> None:
    """The pooled score equals the probe's score of the mean of the outputs."""
    torch.manual_seed(1)
    layer = torch.nn.Linear(3, 6)
    net = torch.nn.Sequential(layer)
    ep = gate_episode(6)
    seen = []
    layer.register_forward_hook(lambda _m, _i, o: seen.append(o.detach().numpy().copy()))
    with tap(net, "0", ep):
        for _ in range(3):
            net(torch.randn(1, 10, 3, requires_grad=True))  # autograd on: detached
    mirror = gate_episode(6)
    for x in seen:
        mirror.push_capture(x[0])
    assert ep.decide(0) == mirror.decide(0)


def test_a_missing_layer_and_a_batch_are_named() -> None:
    net = torch.nn.Sequential(torch.nn.Linear(4, 6))
    with pytest.raises(ValueError, match="no layer '1'"):
        tap(net, "1", None)
    ep = gate_episode(6)
    with tap(net, "0", ep), pytest.raises(ValueError, match="no batch dimension of 1"):
        net(torch.randn(2, 12, 4))


def test_a_lerobot_policy_built_offline_pushes_one_capture_per_forward() -> None:
    pytest.importorskip("lerobot")
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    config = ACTConfig(
        input_features={
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(6,)),
            "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(4,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(6,))},
        chunk_size=20,
        n_action_steps=10,
        dim_model=32,
        n_heads=4,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        device="cpu",
    )
    torch.manual_seed(0)
    policy = ACTPolicy(config).eval()  # random weights, no hub
    ep = gate_episode(32)
    batch = {
        "observation.state": torch.zeros(1, 6),
        "observation.environment_state": torch.ones(1, 4),
    }
    with tap(policy, "model.decoder.layers.0.linear2", ep) as hook, torch.no_grad():
        chunk = policy.predict_action_chunk(batch)  # one forward of the decoder
        assert chunk.shape == (1, 20, 6)
        assert hook.calls == 1 and ep.captures == 1
        d = ep.decide(0)  # 20 positions of d = 32, the first 10 pooled
        policy.reset()
        for _ in range(12):  # select_action refills its 10-step queue twice
            policy.select_action(batch)
        assert hook.calls == 3 and ep.captures == 2
    assert d.mode == "weak" and np.isfinite(d.score)


def test_a_recording_tap_collects_features_for_fit_probe() -> None:
    torch.manual_seed(2)
    net = torch.nn.Sequential(torch.nn.Linear(4, 6))
    with tap(net, "0", record=True) as hook:
        for _ in range(3):
            net(torch.randn(1, 12, 4))
        recorded = hook.take()
    assert len(recorded) == 3 and recorded[0].shape == (12, 6) and hook.recorded == []
    feature = ar.pool(recorded, chunk=10)
    np.testing.assert_allclose(
        feature, np.mean([r[:10] for r in recorded], axis=(0, 1)), rtol=1e-5, atol=1e-6
    )


def test_cpu_tensors_and_contiguous_arrays_are_read_without_a_copy() -> None:
    from aegis_reflex._arrays import as_capture

    t = torch.randn(1, 12, 6)
    view = as_capture(t)
    assert view.__array_interface__["data"][0] == t.data_ptr()  # the tensor's own memory
    x = np.zeros((12, 6), dtype=np.float32)
    assert as_capture(x) is x
    grad = torch.randn(12, 6, requires_grad=True)
    assert as_capture(grad).__array_interface__["data"][0] == grad.data_ptr()
    with pytest.raises(TypeError, match="float32, got float64"):
        as_capture(torch.zeros(12, 6, dtype=torch.float64))


def test_a_batch_above_one_is_refused_and_a_short_capture_says_what_the_tap_read() -> None:
    net = torch.nn.Sequential(torch.nn.Linear(16, 6))
    ep = gate_episode(6)
    batch = r"\(16, 6\) is \[batch × d\] with a batch of 16"
    with tap(net, "0", ep), pytest.raises(ValueError, match=batch):
        net(torch.randn(16, 16))
    assert ep.captures == 0
    # [1 × d]: one position per forward, fewer than the chunk's executed positions.
    short = r"\(1, 6\), read as a capture of 1 positions"
    with tap(net, "0", ep), pytest.raises(ValueError, match=short):
        net(torch.randn(1, 16))


def test_every_kind_of_tensor_pools_as_its_numpy_copy_does() -> None:
    # The in-place torch path must read exactly what numpy would: a view with a
    # storage offset, a leading batch of 1, autograd on; the rest (transposed,
    # float64, float16) goes the general way, converted or refused.
    base = torch.arange(30 * 6, dtype=torch.float32).reshape(30, 6) / 100.0
    tensors = {
        "plain": torch.randn(12, 6),
        "offset view": base[7:19],
        "batch of 1": torch.randn(1, 12, 6),
        "requires grad": torch.randn(12, 6, requires_grad=True),
        "transposed": torch.randn(6, 12).t(),
    }
    for name, t in tensors.items():
        by_torch, by_numpy = gate_episode(6), gate_episode(6)
        by_torch.push_capture(t)
        by_numpy.push_capture(np.ascontiguousarray(t.detach().numpy().reshape(12, 6)))
        a, b = by_torch.decide(0), by_numpy.decide(0)
        assert a.score == b.score, name
        assert by_torch.captures == 0, name
    ep = gate_episode(6)
    with pytest.raises(TypeError, match="float32, got float64"):
        ep.push_capture(torch.zeros(12, 6, dtype=torch.float64))
    with pytest.raises(TypeError, match="float32, got float16"):
        ep.push_capture(torch.zeros(12, 6, dtype=torch.float16))
    with pytest.raises(ValueError, match="capture width d"):
        ep.push_capture(torch.zeros(12, 5))
    with pytest.raises(ValueError):
        ep.push_capture(torch.zeros(2, 12, 6))
    assert ep.captures == 0


def test_dlpack_exchange_and_torch_accessors_read_the_same_capture() -> None:
    # The native module reads a tensor in place through DLPack's C exchange
    # table (torch.Tensor.__dlpack_c_exchange_api__), or through torch's
    # accessors on a torch without one; both must take the same tensors and
    # read the same values, and leave the same ones to the general path.
    from aegis_reflex import _native

    assert hasattr(torch.Tensor, "__dlpack_c_exchange_api__")  # the pinned torch has it
    base = torch.arange(30 * 6, dtype=torch.float32).reshape(30, 6) / 100.0
    taken = {
        "plain": torch.randn(12, 6),
        "offset view": base[7:19],
        "batch of 1": torch.randn(1, 12, 6),
        "one position": torch.randn(1, 1, 6),
        "requires grad": torch.randn(12, 6, requires_grad=True),
        "a column slice that is contiguous": base[:, :6],
    }
    for name, t in taken.items():
        expected = t.detach().numpy().reshape(-1, 6)
        for via in ("dlpack", "accessors"):
            read = _native._read_capture(t, via)
            assert read is not None, (name, via)
            np.testing.assert_array_equal(read, expected, err_msg=f"{name} via {via}")
    left = {
        "transposed": torch.randn(6, 12).t(),
        "every other row": base[::2],
        "float64": torch.zeros(12, 6, dtype=torch.float64),
        "float16": torch.zeros(12, 6, dtype=torch.float16),
        "a batch of 2": torch.zeros(2, 12, 6),
        "four dimensions": torch.zeros(1, 1, 12, 6),
        "one dimension": torch.zeros(6),
        "empty": torch.zeros(0, 6),
        "a subclass (Parameter)": torch.nn.Parameter(torch.zeros(12, 6)),
    }
    for name, t in left.items():
        for via in ("dlpack", "accessors"):
            assert _native._read_capture(t, via) is None, (name, via)
    with pytest.raises(ValueError, match='via must be "dlpack" or "accessors"'):
        _native._read_capture(torch.zeros(12, 6), "numpy")

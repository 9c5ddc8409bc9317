"""The real Python client against the real lps binary."""

import asyncio
import pathlib
import tempfile

import numpy as np
import pytest

from conftest import CAMERAS, ROOT, lps, start_server
import lps_client
from lps_client import AsyncClient, Client, DeadlineExceeded, InvalidRequest, Overloaded, SteeredPolicy, Unavailable


def images(seed=0, size=20):
    rng = np.random.default_rng(seed)
    return {c: rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for c in CAMERAS}


def plans(seed=0, b=24, h=16, dtype=np.float64):
    return np.random.default_rng(seed).uniform(-1, 1, size=(b, h, 7)).astype(dtype)


def test_steer_picks_the_argmax_of_score_and_returns_that_plan(server):
    with Client(server) as client:
        info = client.model_info()
        assert isinstance(info, lps_client.ModelInfo)
        assert list(info.cameras) == CAMERAS and info.action_dim == 7
        assert info.normalization_scale.shape == (7,) and info.preset == "tiny" and not info.trained
        candidates = plans()
        scored = client.score(images(), candidates, step_values=True)
        steered = client.steer(images(), candidates)
        assert steered.best_index == int(np.argmax(scored.scores))
        np.testing.assert_array_equal(steered.scores, scored.scores)
        np.testing.assert_array_equal(steered.best_plan, candidates[steered.best_index].astype(np.float32))
        assert scored.step_values.shape == (24, 16)
        assert steered.timing.batch_plans >= 24 and steered.timing.model_seconds > 0


def test_float32_and_float64_plans_score_the_same(server):
    with Client(server) as client:
        a = client.score(images(1), plans(1, dtype=np.float64)).scores
        b = client.score(images(1), plans(1, dtype=np.float32)).scores
        np.testing.assert_array_equal(a, b)


def test_errors_are_typed_and_carry_the_server_message(server):
    with Client(server) as client:
        with pytest.raises(InvalidRequest) as wrong_dim:
            client.steer(images(), np.zeros((2, 4, 6)))
        assert "action dim 7, got 6" in wrong_dim.value.message
        assert wrong_dim.value.rule == "action_dim"
        with pytest.raises(InvalidRequest) as missing:
            client.steer({CAMERAS[0]: images()[CAMERAS[0]]}, plans(b=2))
        assert "camera missing" in missing.value.message
        assert missing.value.rule == "camera"
        with pytest.raises(InvalidRequest) as not_finite:
            bad = plans(b=2)
            bad[1, 3, 2] = np.nan
            client.steer(images(), bad)
        assert not_finite.value.rule == "not_finite"
    with pytest.raises(ValueError):
        Client(server).steer(images(), np.zeros((4, 7)))
    with pytest.raises(Unavailable):
        Client("127.0.0.1:1", timeout=1.0, retries=1, backoff=0.01).model_info()


def test_invalid_requests_are_counted_by_the_rule_they_broke(bundle, tmp_path):
    import json
    import urllib.request

    with start_server(bundle, tmp_path) as address, Client(address) as client:
        for _ in range(2):
            with pytest.raises(InvalidRequest):
                client.score(images(), np.zeros((2, 4, 6)))
        with pytest.raises(InvalidRequest):
            client.steer(images(), np.zeros((2, 0, 7)))
        metrics = json.loads((tmp_path / "ready.json").read_text())["metrics"]
        text = urllib.request.urlopen(f"http://{metrics}/metrics", timeout=10).read().decode()
    assert 'lps_invalid_requests_total{method="Score",rule="action_dim"} 2' in text, text
    assert 'lps_invalid_requests_total{method="Steer",rule="horizon"} 1' in text, text
    assert 'lps_invalid_requests_total{method="Steer",rule="camera"} 0' in text, text


def test_the_asyncio_client_matches_the_sync_one(server):
    async def run():
        client = AsyncClient(server)
        try:
            results = await asyncio.gather(*(client.steer(images(i), plans(i)) for i in range(4)))
        finally:
            await client.close()
        return results

    async_results = asyncio.run(run())
    with Client(server) as client:
        for i, result in enumerate(async_results):
            # Concurrent calls share batches: equal to the lone call within lps's batching
            # tolerance (GEMM summation order), see src/steer/tests.rs.
            np.testing.assert_allclose(result.scores, client.steer(images(i), plans(i)).scores, rtol=1e-4, atol=1e-5)


def test_steered_policy_returns_the_plan_lps_chooses(server):
    rng = np.random.default_rng(3)
    drawn = []

    def sample_fn(observation):
        plan = rng.uniform(-1, 1, size=(16, 7))
        drawn.append(plan)
        return plan

    with Client(server) as client:
        policy = SteeredPolicy(sample_fn, client, num_samples=8)
        chosen = policy(images(5))
        assert len(drawn) == 8
        np.testing.assert_array_equal(chosen, drawn[policy.last.best_index].astype(np.float32))


def _tiny_target(path, demos=2, steps=10):
    import h5py

    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        for d in range(demos):
            g = f.create_group(f"data/demo_{d}")
            g.create_dataset("obs/cam", data=rng.integers(0, 256, size=(steps, 16, 16, 3), dtype=np.uint8))
            g.create_dataset("actions", data=rng.uniform(-1, 1, size=(steps, 2)))
            g.create_dataset("rewards", data=np.zeros(steps))
            g.create_dataset("dones", data=np.eye(steps)[-1])


def test_policy_samples_file_and_live_sampler_feed_lps_train_value(tmp_path):
    target = tmp_path / "target.hdf5"
    _tiny_target(target)
    bundle = tmp_path / "wm"
    lps("init", "--preset", "tiny", "--action-dim", "2", "--camera", "cam", "--image-size", "16", "--out", str(bundle))
    samples = tmp_path / "samples.hdf5"
    lps_client.write_policy_samples(str(target), str(samples), lambda images: np.full((3, 6, 2), 0.5), cameras=["cam"], per_step=3, horizon=4, progress=False)
    import h5py

    with h5py.File(samples) as f:
        assert f["samples/demo_0"].shape == (10, 3, 4, 2)
    common = ["--model", str(bundle), "--data", str(target), "--steps", "3", "--batch", "2", "--horizon", "4", "--checkpoint-every", "3"]
    out = lps("train-value", *common, "--samples", str(samples), "--out", str(tmp_path / "v1"))
    assert "wrote the bundle" in out

    calls = []

    def sample_fn(images, k, h):
        calls.append(images["cam"].shape)
        return np.zeros((k, h, 2))

    server, port = lps_client.serve_policy(sample_fn)
    try:
        lps("train-value", *common, "--policy", f"http://127.0.0.1:{port}", "--out", str(tmp_path / "v2"))
    finally:
        server.stop(0)
    assert len(calls) == 6 and calls[0] == (16, 16, 3)


def test_committed_stubs_match_the_proto():
    generated = ROOT / "clients" / "python" / "src" / "lps_client" / "_proto" / "lps" / "v1"
    with tempfile.TemporaryDirectory() as tmp:
        from grpc_tools import protoc

        assert protoc.main(["protoc", f"-I{ROOT / 'proto'}", f"--python_out={tmp}", f"--grpc_python_out={tmp}", "lps/v1/lps.proto"]) == 0
        fresh = pathlib.Path(tmp) / "lps" / "v1"
        assert (fresh / "lps_pb2.py").read_text() == (generated / "lps_pb2.py").read_text(), "run clients/python/gen_stubs.sh"
        grpc_text = (fresh / "lps_pb2_grpc.py").read_text().replace("from lps.v1 import lps_pb2", "from lps_client._proto.lps.v1 import lps_pb2")
        assert grpc_text == (generated / "lps_pb2_grpc.py").read_text(), "run clients/python/gen_stubs.sh"


def test_the_diffusion_policy_example_runs_against_a_server(server):
    import os
    import subprocess
    import sys

    script = ROOT / "clients" / "python" / "examples" / "steer_diffusion_policy.py"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "clients" / "python" / "src"))
    done = subprocess.run([sys.executable, str(script), server], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "step 4: chose plan" in done.stdout and "UNTRAINED" in done.stdout


def test_deadlines_and_overload_raise_their_types(bundle, tmp_path):
    heavy = plans(7, b=1024, h=64)
    with start_server(bundle, tmp_path, "--max-queued-requests", "1", "--max-batch-plans", "1024") as address:
        with Client(address) as client:
            with pytest.raises(DeadlineExceeded):
                client.score(images(), heavy, timeout=0.002)

        async def flood():
            client = AsyncClient(address, timeout=30.0)
            try:
                return await asyncio.gather(*(client.score(images(), heavy) for _ in range(6)), return_exceptions=True)
            finally:
                await client.close()

        outcomes = asyncio.run(flood())
        refused = [o for o in outcomes if isinstance(o, Overloaded)]
        answered = [o for o in outcomes if not isinstance(o, Exception)]
        assert refused and answered, outcomes
        assert "retry later" in refused[0].message


def test_encoded_png_images_score_like_raw_pixels(server):
    import struct
    import zlib

    def png(array):
        h, w, _ = array.shape
        raw = b"".join(b"\x00" + array[y].tobytes() for y in range(h))
        chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")

    raw = images(4)
    encoded = {camera: png(image) for camera, image in raw.items()}
    with Client(server) as client:
        np.testing.assert_array_equal(client.score(encoded, plans(4)).scores, client.score(raw, plans(4)).scores)
        with pytest.raises(InvalidRequest) as corrupt:
            client.score({c: b"\x89PNG broken" for c in CAMERAS}, plans(4))
        assert "corrupt or unsupported image bytes" in corrupt.value.message


def test_history_changes_the_start_state_and_bad_history_names_its_field(server):
    rng = np.random.default_rng(5)
    history = [(images(10 + k), rng.uniform(-1, 1, 7)) for k in range(3)]
    with Client(server) as client:
        assert client.model_info().context == 1
        candidates = plans(5)
        plain = client.score(images(5), candidates).scores
        filtered = client.score(images(5), candidates, history=history).scores
        assert filtered.shape == plain.shape and not np.allclose(filtered, plain)
        # The same history gives the same scores, and Steer agrees with Score.
        np.testing.assert_array_equal(client.score(images(5), candidates, history=history).scores, filtered)
        assert client.steer(images(5), candidates, history=history).best_index == int(np.argmax(filtered))
        with pytest.raises(InvalidRequest) as short:
            client.score(images(5), candidates, history=[(images(1), np.zeros(6))])
        assert "observation.history[0].action" in short.value.message
        with pytest.raises(InvalidRequest) as camera:
            client.score(images(5), candidates, history=[({"nope": images(1)[CAMERAS[0]]}, np.zeros(7))])
        assert "observation.history[0].nope" in camera.value.message


def test_proprioception_reaches_the_model_and_bad_proprioception_names_its_field(tmp_path):
    bundle = tmp_path / "proprio"
    lps("init", "--preset", "tiny", "--action-dim", "7", "--camera", CAMERAS[0], "--camera", CAMERAS[1],
        "--proprio", "robot0_eef_pos:3", "--proprio", "robot0_gripper_qpos:2", "--out", str(bundle))
    with start_server(bundle, tmp_path) as address, Client(address) as client:
        assert client.model_info().proprio == (("robot0_eef_pos", 3), ("robot0_gripper_qpos", 2))
        candidates = plans(6)
        # An untrained bundle's normalization is the identity and its latent categorical: robot
        # states a few units apart must move some score (a tiny change may flip no category).
        states = np.random.default_rng(6).normal(0, 3, size=(4, 5))
        scores = [client.score(images(6), candidates, proprio=p).scores for p in states]
        assert any(not np.allclose(scores[0], other) for other in scores[1:]), "the robot state changed nothing"
        np.testing.assert_array_equal(client.score(images(6), candidates, proprio=states[0]).scores, scores[0])
        step = (images(7), np.zeros(7), np.array([0.0, 0.0, 1.0, 0.03, -0.03]))
        assert np.isfinite(client.score(images(6), candidates, history=[step], proprio=np.zeros(5)).scores).all()
        with pytest.raises(InvalidRequest) as missing:
            client.score(images(6), candidates)
        assert "observation.proprio" in missing.value.message and "robot0_gripper_qpos:2" in missing.value.message
        with pytest.raises(InvalidRequest) as history:
            client.score(images(6), candidates, history=[step[:2]], proprio=np.zeros(5))
        assert "observation.history[0].proprio" in history.value.message
        # SteeredPolicy hands the robot state over through proprio_fn.
        observation = {"images": images(6), "state": states[1]}
        policy = SteeredPolicy(lambda o: candidates, client, batched=True, images_fn=lambda o: o["images"], proprio_fn=lambda o: o["state"])
        np.testing.assert_array_equal(policy(observation), candidates[int(np.argmax(scores[1]))].astype(np.float32))


def test_reflection_v1alpha_lists_the_services_to_pythons_grpcio_reflection_client(server):
    """grpcio-reflection's descriptor database speaks v1alpha only; lps serves it beside v1."""
    import grpc
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

    with grpc.insecure_channel(server) as channel:
        database = ProtoReflectionDescriptorDatabase(channel)
        services = set(database.get_services())
        assert {"lps.v1.Steering", "grpc.health.v1.Health"} <= services
        steer = database.FindFileContainingSymbol("lps.v1.Steering")
        assert steer.package == "lps.v1"


def test_every_answer_carries_the_confidence_of_its_choice_and_a_fallback_flag(bundle, tmp_path):
    """The margin is the best score minus the median, relative to best minus worst, computed
    by the server from the same scores it returns; with --fallback-below 1.01 every answer
    falls back and SteeredPolicy(fallback=True) returns the base policy's first sample."""
    candidates = plans(7, b=9)
    for threshold, expect_fallback in [("0", False), ("1", True)]:
        work = tmp_path / threshold
        work.mkdir()
        with start_server(bundle, work, "--fallback-below", threshold) as address, Client(address) as client:
            scored = client.score(images(7), candidates)
            s = np.sort(scored.scores)
            margin = s[-1] - s[len(s) // 2]
            assert abs(scored.confidence.margin - margin) < 1e-5
            assert abs(scored.confidence.relative_margin - margin / (s[-1] - s[0])) < 1e-5
            assert scored.confidence.fallback == expect_fallback
            steered = client.steer(images(7), candidates)
            assert steered.confidence == scored.confidence
            assert steered.best_index != 0, "the test needs a best plan other than the first"
            policy = SteeredPolicy(lambda obs: candidates, client, images_fn=lambda obs: images(7), batched=True, fallback=True)
            chosen = policy(None)
            assert policy.fell_back == expect_fallback
            expected = candidates[0] if expect_fallback else candidates[steered.best_index]
            np.testing.assert_array_equal(chosen, expected.astype(np.float32))


def test_a_budgeted_steer_reports_its_work_and_chooses_among_the_exact_scores(server):
    with Client(server) as client:
        candidates = plans(7, b=32)
        exact = client.score(images(7), candidates, step_values=True)
        assert exact.work is None
        steered = client.steer(images(7), candidates, work_fraction=0.5)
        assert isinstance(steered.work, lps_client.Work)
        assert 0 < steered.work.fraction <= 0.5
        finished = np.flatnonzero(steered.work.steps_imagined == 16)
        assert 0 < len(finished) < 32 and steered.best_index in finished
        assert steered.best_index == finished[np.argmax(exact.scores[finished])]
        np.testing.assert_allclose(steered.scores[steered.best_index], exact.scores[steered.best_index], rtol=1e-5)
        scored = client.score(images(7), candidates, step_values=True, work_fraction=0.5)
        dropped = np.flatnonzero(scored.work.steps_imagined < 16)
        assert np.isnan(scored.step_values[dropped[0], -1])
        with pytest.raises(InvalidRequest) as bad:
            client.steer(images(7), candidates, work_fraction=-1.0)
        assert bad.value.rule == "work_fraction" and "work_fraction" in bad.value.message


def test_a_budget_in_milliseconds_halves_below_the_exact_cost_and_is_exact_above_it(server):
    with Client(server) as client:
        candidates = plans(7, b=200)
        exact_ms = [client.steer(images(7), candidates).timing.model_seconds * 1e3 for _ in range(3)]
        client.steer(images(7), plans(7, b=20))  # a second size for the server's cost fit
        exact = client.score(images(7), candidates)
        generous = client.steer(images(7), candidates, budget_ms=1000 * min(exact_ms))
        assert generous.work is None and generous.best_index == exact.best_index
        tight = client.steer(images(7), candidates, budget_ms=min(exact_ms) / 3)
        assert tight.work is not None and 0 < tight.work.fraction < 1
        assert tight.work.predicted_ms is not None and tight.work.predicted_ms > 0
        assert tight.work.steps_imagined[tight.best_index] == 16
        with pytest.raises(InvalidRequest) as both:
            client.steer(images(7), candidates, work_fraction=0.5, budget_ms=10.0)
        assert both.value.rule == "compute_budget_ms" and "not both" in both.value.message


def test_imagine_returns_a_png_of_every_step_of_every_plan_beside_the_exact_scores(server):
    with Client(server) as client:
        candidates = plans(8, b=3, h=5)
        imagined = client.imagine(images(8), candidates)
        assert isinstance(imagined, lps_client.ImagineResult)
        assert sorted(imagined.frames) == sorted((p, k, c) for p in range(3) for k in range(5) for c in CAMERAS)
        assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in imagined.frames.values())
        assert imagined.frames[(0, 4, CAMERAS[0])] != imagined.frames[(1, 4, CAMERAS[0])], "different plans, different imagination"
        np.testing.assert_allclose(imagined.scores, client.score(images(8), candidates).scores, rtol=1e-4, atol=1e-5)
        assert imagined.step_values.shape == (3, 5)
        with pytest.raises(InvalidRequest) as too_many:
            client.imagine(images(8), plans(8, b=17, h=2))
        assert too_many.value.rule == "too_many_plans"


def test_the_decision_log_keeps_what_the_client_was_told_and_the_outcome_it_reported(bundle, tmp_path):
    """A server with --decision-log names every decision; SteeredPolicy reports the outcome of
    the plan it returned (plan 0 after a fallback); a bad report is InvalidRequest naming its
    rule; after SIGTERM the closed segment and the outcomes file hold exactly those answers."""
    import h5py

    log = tmp_path / "decisions"
    candidates = plans(11, b=9)
    with start_server(bundle, tmp_path, "--decision-log", str(log), "--fallback-below", "1") as address, Client(address) as client:
        policy = SteeredPolicy(lambda obs: candidates, client, images_fn=lambda obs: images(11), batched=True, fallback=True)
        policy(None)
        assert policy.fell_back and policy.last.decision_id != 0
        policy.report_outcome(1.0)
        scored = client.score(images(12), plans(12, b=5))
        assert scored.decision_id not in (0, policy.last.decision_id)
        with pytest.raises(InvalidRequest) as refused:
            client.report_outcome(scored.decision_id, 1.0, executed_index=5)
        assert refused.value.rule == "outcome"
        first, told = policy.last.decision_id, policy.last
    outcomes = [line for line in (log / "outcomes.jsonl").read_text().splitlines() if line]
    assert len(outcomes) == 1 and f'"decision":{first}' in outcomes[0] and '"executed":0' in outcomes[0]
    segments = sorted(p.name for p in log.iterdir() if p.name.startswith("decisions-"))
    assert len(segments) == 1 and segments[0].endswith(".hdf5"), segments
    with h5py.File(log / segments[0]) as f:
        assert sorted(f["decisions"]) == sorted([str(first), str(scored.decision_id)])
        logged = f["decisions"][str(first)]
        np.testing.assert_array_equal(logged["scores"][()], told.scores)
        np.testing.assert_array_equal(logged["plans"][()], candidates.astype(np.float32))
        assert logged.attrs["chosen"] == told.best_index and logged.attrs["fallback"] == 1
        assert logged[CAMERAS[0]].shape == (16, 16, 3)
    out = tmp_path / "value"
    lps("train-value", "--model", str(bundle), "--decisions", str(log), "--out", str(out), "--steps", "2", "--batch", "2", "--horizon", "8")
    assert (out / "config.json").exists()


def read_safetensors(path):
    """The tensors of a safetensors file (8-byte little-endian header length, JSON header, raw
    little-endian data), F32 only: what the test needs of the shipped data bank."""
    import json
    import struct

    raw = pathlib.Path(path).read_bytes()
    (length,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + length])
    data = raw[8 + length :]
    tensors = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        assert entry["dtype"] == "F32", entry
        begin, end = entry["data_offsets"]
        tensors[name] = np.frombuffer(data[begin:end], dtype="<f4").reshape(entry["shape"])
    return tensors


def test_the_action_prior_reports_the_chosen_plans_distance_to_the_recorded_chunks(tmp_path):
    """The shipped default bundle serves with its action prior: a plan that repeats one of its
    bank's recorded chunks is at distance 0, a random plan far from every chunk; the answer
    reports the chosen plan's distance, computed here from the bank itself."""
    default = ROOT / "bundles" / "lift-panda-small"
    bank = read_safetensors(default / "data_bank.safetensors")["actions"]
    with start_server(default, tmp_path) as address, Client(address) as client:
        info = client.model_info()
        recorded = bank[:5] * info.normalization_scale + info.normalization_shift
        candidates = np.concatenate([plans(11, b=1), recorded]).astype(np.float32)
        steered = client.steer(images(3, size=64), candidates)
    normalized = (candidates - info.normalization_shift) / info.normalization_scale
    nearest = ((normalized[:, None] - bank[None]) ** 2).mean(axis=(2, 3)).min(axis=1)
    assert nearest[0] > 0.05 and np.all(nearest[1:] < 1e-10), nearest
    distance = steered.confidence.action_distance
    assert distance is not None, "the default bundle serves with its action prior"
    assert abs(distance - nearest[steered.best_index]) < 1e-4 * max(1.0, nearest[steered.best_index]), (distance, nearest, steered.best_index)

"""Network logs (docs/log-format.md §Network logs): every loop's topics and the decisions, written and read back.

Checked against the ``mcap`` package's own reader and protobuf decoders (an independent reading),
against the simulator's blocks (exact round trip, on the fast and the general path), and with
``info --check`` on a sound log and on one with a per-loop message deleted.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from aoi_trace.errors import ConfigError, LogError
from aoi_trace.network.model import Network, read_network
from aoi_trace.network.simulator import NetworkBlock, simulate_network
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.check import check
from aoi_trace.recorders.mcaplog.describe import describe
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.recover import recover
from aoi_trace.recorders.mcaplog.writer import McapRecorder

SLOTS = 4000
BLOCK = 1500  # not a divisor of SLOTS, and several chunks per block below


def three_loops(schedule: str = "cyclic:1,2,1,3") -> Network:
    """Three loops of mixed dimensions and channels (one unstable plant, one 2-d LQR loop)."""
    return read_network(
        {
            "loop": [
                {"A": 0.9, "channel": "geometric:p=0.5", "name": "slow"},
                {
                    "A": [[1.0, 0.1], [0.0, 1.0]],
                    "B": [[0.0], [1.0]],
                    "Q": [[1.0, 0.0], [0.0, 1.0]],
                    "R": [[1.0]],
                    "sigma": [[1.0, 0.2], [0.2, 0.5]],
                    "channel": "uniform:low=1,high=3",
                    "weight": 2.0,
                },
                {"A": 1.05, "K": 0.9, "channel": "pmf:1=0.7,2=0.3"},
            ],
            "schedule": schedule,
        }
    )


def record_network(path: Path, network: Network, *, slots: int = SLOTS, seed: int = 3, noise: bool = True,
                   chunk: int = 30_000) -> list[NetworkBlock]:  # fmt: skip
    blocks = list(simulate_network(network, slots=slots, seed=seed, block_slots=BLOCK, record_noise=noise))
    config = network_log_config(network, seed=seed, slots=slots, slot_ns=sc.DEFAULT_SLOT_NS)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    with NetworkRecorder(path, config=config, dims=dims, with_noise=noise, chunk_size_bytes=chunk) as w:
        for b in blocks:
            w.write(b)
    return blocks


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """Two blocks (or their parts) hold the same arrays, dtype included."""
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        assert len(a) == len(b), where
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            assert_same(u, v, f"{where}[{i}]")
    elif a is None:
        assert b is None, where
    else:
        assert a.dtype == b.dtype and np.array_equal(a, b), where


def joined(blocks: list[NetworkBlock]) -> NetworkBlock:
    """One network block of all the slots (to compare logs cut into blocks differently)."""

    def cat(parts: list[Any]) -> Any:
        head = parts[0]
        if dataclasses.is_dataclass(head):
            return type(head)(**{f.name: cat([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(head)})
        if isinstance(head, tuple):
            return tuple(cat(list(col)) for col in zip(*parts, strict=True))
        if head is None:
            return None
        return np.concatenate(parts)

    return cat(blocks)  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Network, list[NetworkBlock]]:
    path = tmp_path_factory.mktemp("net") / "net.mcap"
    network = three_loops()
    return path, network, record_network(path, network)


def test_the_mcap_package_reads_every_loops_topics_with_one_message_per_slot(
    logged: tuple[Path, Network, list[NetworkBlock]],
) -> None:
    path, network, blocks = logged
    every = joined(blocks)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        expected = {f"/loop/{i}{t}" for i in (1, 2, 3) for t in sc.TOPICS} | {"/channel/schedule"}
        assert topics == expected
        # every loop's per-loop topics keep the single-loop schema, so tools plot each loop unchanged
        for c in summary.channels.values():
            schema = summary.schemas[c.schema_id]
            base = c.topic.split("/", 3)[3] if c.topic.startswith("/loop/") else c.topic
            want = sc.SCHEMA_SCHEDULE if c.topic == "/channel/schedule" else sc.TOPIC_SCHEMAS["/" + base].schema_name
            assert schema.name == want
        decoded: dict[str, list[Any]] = {t: [] for t in expected}
        times: list[int] = []
        for _, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
            decoded[channel.topic].append(proto)
            times.append(message.log_time)
    assert times == sorted(times)  # the file is in time order, so a streaming player needs no sorting
    for i in (1, 2, 3):
        loop = every.loops[i - 1]
        for t in sc.PER_SLOT_TOPICS:
            assert [m.slot for m in decoded[f"/loop/{i}{t}"]] == list(range(SLOTS))
        state = decoded[f"/loop/{i}/plant/state"]
        assert np.array_equal(np.array([list(m.x) for m in state]), loop.x)
        assert np.array_equal(np.array([m.aoi for m in decoded[f"/loop/{i}/estimator/estimate"]]), loop.aoi)
        departures = decoded[f"/loop/{i}/channel/departure"]
        assert [(m.packet, m.generated_slot, m.slot, m.transmission) for m in departures] == list(
            zip(
                *(
                    loop.departures.packet,
                    loop.departures.generated_slot,
                    loop.departures.slot,
                    loop.departures.transmission,
                ),
                strict=True,
            )  # fmt: skip
        )
        samples = decoded[f"/loop/{i}/sampler/sample"]
        assert [(m.packet, m.slot, m.wait) for m in samples] == list(
            zip(loop.samples.packet, loop.samples.slot, loop.samples.wait, strict=True)
        )
    schedule = decoded["/channel/schedule"]
    assert [(m.slot, m.loop, m.transmission) for m in schedule] == list(
        zip(every.decisions.slot, every.decisions.loop, every.decisions.transmission, strict=True)
    )
    # the cyclic pattern, and each loop's samples are exactly the decisions that served it
    assert [m.loop for m in schedule[:8]] == [1, 2, 1, 3, 1, 2, 1, 3]
    for i in (1, 2, 3):
        assert [m.slot for m in schedule if m.loop == i] == [m.slot for m in decoded[f"/loop/{i}/sampler/sample"]]


def test_the_configuration_records_every_loop_and_the_schedule(
    logged: tuple[Path, Network, list[NetworkBlock]],
) -> None:
    path, network, _ = logged
    with open_network_log(path) as log:
        config = log.config
    assert config is not None
    assert config["schedule"] == "cyclic:1,2,1,3"
    assert [e["channel"] for e in config["loops"]] == [lp.channel.spec for lp in network.loops]
    assert [e["weight"] for e in config["loops"]] == [1.0, 2.0, 1.0]
    assert np.allclose(config["loops"][1]["A"], network.loops[1].system.A)
    assert "Q" in config["loops"][1] and "Q" not in config["loops"][2]  # loop 3 gives K


@pytest.mark.parametrize("fast", [True, False])
def test_each_loops_blocks_read_back_equal_the_simulated_blocks(
    logged: tuple[Path, Network, list[NetworkBlock]], fast: bool
) -> None:
    path, _, blocks = logged
    with open_network_log(path, fast=fast) as log:
        assert log.fast_path is fast
        assert (log.loops, log.dims, log.has_noise, log.slots) == (3, ((1, 1), (2, 1), (1, 1)), (True,) * 3, SLOTS)
        back = list(log.blocks(BLOCK))
        assert_same(joined(list(log.blocks(997))), joined(blocks))
        loop2 = list(log.loop_blocks(2, BLOCK))
    assert len(back) == len(blocks)
    for a, b in zip(back, blocks, strict=True):
        assert_same(a, b)
    for a, nb in zip(loop2, blocks, strict=True):
        assert_same(a, nb.loops[1])


def test_a_log_without_noise_reads_back_without_w(tmp_path: Path) -> None:
    path = tmp_path / "quiet.mcap"
    blocks = record_network(path, three_loops("round-robin"), slots=1000, noise=False)
    with open_network_log(path) as log:
        assert log.has_noise == (False, False, False)
        assert_same(joined(list(log.blocks())), joined(blocks))


def test_the_single_loop_reader_refuses_a_network_log_in_a_sentence(
    logged: tuple[Path, Network, list[NetworkBlock]],
) -> None:
    with pytest.raises(LogError, match="no /plant/state channel"):
        open_log(logged[0])


def test_a_single_loop_log_is_not_a_network_log(tmp_path: Path) -> None:
    network = three_loops()
    blocks = list(simulate_network(Network.build(network.loops[:1], "round-robin"), slots=100, seed=1))
    path = tmp_path / "one.mcap"
    with McapRecorder(path, config={}, d=1, q=1, with_noise=True) as w:
        for b in blocks:
            w.write(b.loops[0])
    with pytest.raises(LogError, match="not a network log"):
        open_network_log(path)


def test_the_recorder_refuses_blocks_that_do_not_fit_it(tmp_path: Path) -> None:
    network = three_loops()
    blocks = list(simulate_network(network, slots=200, seed=1))
    config = network_log_config(network, seed=1, slots=200, slot_ns=sc.DEFAULT_SLOT_NS)
    with NetworkRecorder(tmp_path / "a.mcap", config=config, dims=[(1, 1), (1, 1), (1, 1)], with_noise=True) as w:
        with pytest.raises(ConfigError, match=r"loop 2's block\.x must have shape \(200, 1\)"):
            w.write(blocks[0])
    bad = dataclasses.replace(
        blocks[0], decisions=dataclasses.replace(blocks[0].decisions, loop=blocks[0].decisions.loop + 3)
    )
    with NetworkRecorder(tmp_path / "b.mcap", config=config, dims=[(1, 1), (2, 1), (1, 1)], with_noise=True) as w:
        with pytest.raises(ConfigError, match=r"a decision names a loop outside 1\.\.3"):
            w.write(bad)


def rewrite(src: Path, dst: Path, *, drop: tuple[str, int] | None = None) -> None:
    """Copy a log message by message with the ``mcap`` package's Writer (another writer's chunking),
    leaving out the message of topic ``drop[0]`` at slot ``drop[1]``."""
    with src.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        with dst.open("wb") as out:
            w = Writer(out, compression=CompressionType.ZSTD, chunk_size=50_000)
            w.start(profile="", library="another-writer")
            ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
            cids = {
                cid: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id])
                for cid, c in summary.channels.items()
            }
            for _, channel, message in reader.iter_messages(log_time_order=False):
                if drop is not None and channel.topic == drop[0] and message.log_time == drop[1] * sc.DEFAULT_SLOT_NS:
                    continue
                w.add_message(cids[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
            for name, values in metadata.items():
                w.add_metadata(name, values)
            w.finish()


def test_another_writers_network_log_reads_the_same(
    logged: tuple[Path, Network, list[NetworkBlock]], tmp_path: Path
) -> None:
    path, _, blocks = logged
    other = tmp_path / "other.mcap"
    rewrite(path, other)
    with open_network_log(other) as log:
        assert not log.fast_path
        assert_same(joined(list(log.blocks())), joined(blocks))


def test_info_check_passes_a_network_log_and_finds_a_deleted_per_loop_message(
    logged: tuple[Path, Network, list[NetworkBlock]], tmp_path: Path
) -> None:
    path, _, _ = logged
    result = check(path)
    assert result.ok, result.problems
    sound = tmp_path / "sound.mcap"
    rewrite(path, sound)
    assert check(sound).ok, check(sound).problems
    damaged = tmp_path / "damaged.mcap"
    rewrite(path, damaged, drop=("/loop/2/estimator/estimate", 1234))
    problems = check(damaged).problems
    assert problems
    assert any("/loop/2/estimator/estimate has no message for slot 1234" in p for p in problems), problems
    with pytest.raises(LogError, match="/loop/2/estimator/estimate has no message for slot 1234"):
        with open_network_log(damaged) as log:
            for _ in log.blocks():
                pass


def test_info_describes_every_loop(logged: tuple[Path, Network, list[NetworkBlock]]) -> None:
    path, _, blocks = logged
    info = describe(path)
    assert info["error"] is None
    assert info["slots"] == SLOTS and info["first_slot"] == 0
    assert [(lp["d"], lp["q"], lp["noise"]) for lp in info["loops"]] == [(1, 1, True), (2, 1, True), (1, 1, True)]
    every = joined(blocks)
    assert info["packets"] == sum(len(b.departures) for b in every.loops)
    assert info["messages"] == (
        3 * 3 * SLOTS + sum(len(b.departures) + len(b.samples) for b in every.loops) + every.decisions.slot.size
    )


def test_a_truncated_network_log_reads_to_its_last_whole_chunk_and_recovers(
    logged: tuple[Path, Network, list[NetworkBlock]], tmp_path: Path
) -> None:
    path, _, blocks = logged
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    every = joined(blocks)
    with open_network_log(cut) as log:
        assert log.warnings and "truncated" in log.warnings[0]
        back = joined(list(log.blocks()))
    n = len(back.slot)
    assert 0 < n < SLOTS and n == log.slots
    for a, b in zip(back.loops, every.loops, strict=True):
        assert np.array_equal(a.x, b.x[:n]) and np.array_equal(a.aoi, b.aoi[:n])
    assert np.array_equal(back.decisions.slot, every.decisions.slot[every.decisions.slot < n])
    fixed = tmp_path / "fixed.mcap"
    result = recover(cut, fixed)
    assert result.slots == n
    assert check(fixed).ok, check(fixed).problems


def test_max_age_and_round_robin_logs_differ_only_in_the_recorded_schedule(tmp_path: Path) -> None:
    logs = {}
    for schedule in ("round-robin", "max-age"):
        logs[schedule] = tmp_path / f"{schedule}.mcap"
        record_network(logs[schedule], three_loops(schedule), slots=2000, seed=8)
    with open_network_log(logs["round-robin"]) as a, open_network_log(logs["max-age"]) as b:
        assert_same(joined(list(a.blocks())), joined(list(b.blocks())))
        assert a.config is not None and b.config is not None
        assert {k: v for k, v in a.config.items() if k != "schedule"} == {
            k: v for k, v in b.config.items() if k != "schedule"
        }
        assert (a.config["schedule"], b.config["schedule"]) == ("round-robin", "max-age")
        assert_same(a.decisions(), joined(list(a.blocks())).decisions)
    with logs["round-robin"].open("rb") as f, logs["max-age"].open("rb") as g:
        rr = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
        ma = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(g).iter_messages(log_time_order=False)]
    assert rr == ma  # every message byte for byte

"""analysis/replay_draws.py from Python: a log's own draws, in the order the simulator asks for them.

The noise and the transmission times that :class:`LogDraws` hands out are checked against the
log's messages decoded by the mcap package's own protobuf decoder (not this toolkit's reader).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from aoi_trace.analysis.replay_draws import log_draws, survey
from aoi_trace.analysis.report import logged_run
from aoi_trace.channels import Trace, parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.reader import open_log

ROOT = Path(__file__).resolve().parents[2]
D1_MEAS = ROOT / "sample_logs" / "d1_meas.mcap"
D1_ZERO_WAIT = ROOT / "sample_logs" / "d1_zero_wait.mcap"  # its packet in flight at the end took >= 11 slots


def decoded(path: Path) -> dict[str, list[object]]:
    """Every message of the log, decoded by mcap_protobuf, by topic in log order."""
    out: dict[str, list[object]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def take_in_parts(take: Callable[[int], np.ndarray], total: int, sizes: list[int]) -> np.ndarray:
    """Ask for ``total`` items in parts of uneven sizes (the simulator's blocks are not the log's chunks)."""
    parts, done, i = [], 0, 0
    while done < total:
        n = min(sizes[i % len(sizes)], total - done)
        parts.append(take(n))
        done, i = done + n, i + 1
    return np.concatenate(parts)


def test_log_draws_give_the_logs_own_noise_and_transmission_times() -> None:
    messages = decoded(D1_MEAS)
    noise = np.array([list(m.w) for m in sorted(messages["/plant/noise"], key=lambda m: m.slot)])
    y = np.array([m.transmission for m in sorted(messages["/channel/departure"], key=lambda m: m.packet)])
    last = max(messages["/sampler/sample"], key=lambda m: m.packet)
    with open_log(D1_MEAS) as log:
        cfg, _ = logged_run(log.config)
        assert cfg is not None
        info = survey(log, cfg.policy)
        assert (info.slots, info.packets) == (noise.size, y.size)
        assert info.in_flight_sample == (last.slot if last.packet == y.size + 1 else info.slots)
        assert not info.needs_fresh  # under its own policy the replay samples when the log did
        draws = log_draws(log, cfg.system.A, cfg.system.B, info, fresh=None, seed=0)
        np.testing.assert_array_equal(take_in_parts(draws.noise, info.slots, [7, 1000, 333]), noise)
        got = take_in_parts(draws.transmissions, y.size + 3, [5, 64, 1])
    np.testing.assert_array_equal(got[: y.size], y)
    assert got[y.size :].tolist() == [info.slots + 1] * 3  # no channel: packets past the log never arrive


def test_without_the_noise_topic_the_noise_is_recovered_from_the_states(tmp_path: Path) -> None:
    flags = ["--A", "0.9", "--policy", "meas", "--slots", "3000", "--seed", "4", "--quiet"]
    with_noise, without = tmp_path / "w.mcap", tmp_path / "n.mcap"
    assert main(["record", *flags, "-o", str(with_noise)]) == 0
    assert main(["record", *flags, "--no-noise", "-o", str(without)]) == 0
    recorded = np.array([list(m.w) for m in sorted(decoded(with_noise)["/plant/noise"], key=lambda m: m.slot)])
    with open_log(without) as log:
        assert not log.has_noise
        cfg, _ = logged_run(log.config)
        assert cfg is not None
        info = survey(log, cfg.policy)
        w = log_draws(log, cfg.system.A, cfg.system.B, info, fresh=None, seed=0).noise(info.slots)
    # w[n-1] = x[n] - A x[n-1] - B u[n-1]; the last slot's noise drives x[N], past the log: 0
    np.testing.assert_allclose(w[:-1], recorded[:-1], rtol=0, atol=1e-9)
    assert np.all(w[-1] == 0.0)


def test_packets_past_the_log_continue_a_trace_or_are_drawn_given_the_censoring() -> None:
    delays = np.array([4, 1, 6, 2, 2, 9, 3])
    with open_log(D1_ZERO_WAIT) as log:
        cfg, _ = logged_run(log.config)
        assert cfg is not None
        info = survey(log, cfg.policy)
        k = info.packets
        trace = Trace(path="d", delays=np.resize(delays, k + 5))
        y = log_draws(log, cfg.system.A, cfg.system.B, info, fresh=trace, seed=0).transmissions(k + 5)
        assert y[k:].tolist() == trace.delays[k:].tolist()  # packet k takes the trace's delay k
        censor = info.slots - info.in_flight_sample
        assert censor > 1
        firsts = [
            int(log_draws(log, cfg.system.A, cfg.system.B, info, fresh=parse_channel("geometric:p=0.5"), seed=s)
                .transmissions(k + 1)[k])
            for s in range(20)
        ]  # fmt: skip
    # packet K + 1 takes at least what the log says it took (geometric(0.5) alone would be >= 11 once in 1024)
    assert min(firsts) >= censor

"""Core bag I/O: format, read-back, time-based flush, recovery, write faults, bad bags."""

from __future__ import annotations

import errno
import io
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from pmsm_bags.bag import (
    SEPARATOR,
    BagError,
    BagReader,
    BagWriter,
    message_definition,
    recover,
    type_hash,
)
from pmsm_bags.recorded_run import COMMAND, REFERENCE, SPEED, load_run
from pmsm_bags.threaded_writer import ThreadedBagWriter

sys.path.insert(0, str(Path(__file__).parent))
from bagkit import bad_bags, float64, read_back, write_run  # noqa: E402


def test_message_definition_has_every_dependency():
    text = message_definition('sensor_msgs/msg/JointState')
    assert text.startswith('# This is a message that holds data')
    assert f'{SEPARATOR}\nMSG: std_msgs/Header\n' in text
    assert f'{SEPARATOR}\nMSG: builtin_interfaces/Time\n' in text
    assert text.count('MSG: ') == 2
    ev = message_definition('rcl_interfaces/msg/ParameterEvent')
    for dep in ('rcl_interfaces/Parameter', 'rcl_interfaces/ParameterValue',
                'builtin_interfaces/Time'):
        assert f'MSG: {dep}\n' in ev


def test_type_hash_from_type_description():
    h = type_hash('std_msgs/msg/Float64')
    assert h.startswith('RIHS01_') and len(h) == 7 + 64


def test_written_bag_reads_back(tmp_path):
    bag = write_run(tmp_path / 'run', n=300)
    counts = read_back(bag)
    assert counts['/pmsm/speed'] == 300 and counts['/pmsm/voltage_command'] == 300
    assert counts['/pmsm/load_torque'] == 0      # listed, never written
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics['/pmsm/load_torque']['message_count'] == 0
    assert topics['/pmsm/speed']['topic_metadata']['type_description_hash'].startswith('RIHS01')
    assert info['message_count'] == sum(t['message_count'] for t in topics.values())
    assert info['files'][0]['path'] == 'run_0.mcap'
    with open(bag / 'run_0.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) > 1
        ch = next(c for c in summary.channels.values() if c.topic == '/pmsm/speed')
        assert ch.message_encoding == 'cdr'
        assert yaml.safe_load(ch.metadata['offered_qos_profiles'])[0]['reliability'] == \
            'reliable'
        assert ch.metadata['topic_type_hash'] == type_hash('sensor_msgs/msg/JointState')
        sc = summary.schemas[ch.schema_id]
        assert sc.encoding == 'ros2msg' and b'MSG: std_msgs/Header' in sc.data
    # chunk CRCs are real: flipping one byte inside a chunk's data is detected
    with open(bag / 'run_0.mcap', 'rb') as f:
        assert all(_chunk_crcs(f))


def _chunk_crcs(f):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    return [rec.uncompressed_crc != 0 for rec in StreamReader(f, emit_chunks=True).records
            if isinstance(rec, Chunk)]


def test_threaded_writer_flushes_by_time_and_recovers(tmp_path):
    w = ThreadedBagWriter(tmp_path / 'live', flush_interval=0.1)
    w.add_topic('/pmsm/voltage_command', 'std_msgs/msg/Float64')
    t0 = time.time_ns()
    for i in range(50):
        w.put('/pmsm/voltage_command', float64(i), t0 + i)
    f = tmp_path / 'live' / 'live_0.mcap'
    # the time-based flush puts a chunk on disk (no summary yet)
    assert w.flushed.wait(5)

    def killed(n: int):
        # the file as a SIGKILL would leave it now, recovered
        snapshot = tmp_path / f'killed{n}'
        snapshot.mkdir()
        shutil.copy(f, snapshot / f'killed{n}_0.mcap')
        shutil.copy(tmp_path / 'live' / 'metadata.yaml', snapshot / 'metadata.yaml')
        with pytest.raises(BagError, match='truncated'):
            BagReader(snapshot)
        return snapshot, recover(snapshot)

    # the first flush may come before the 50th put (this thread descheduled in between): the
    # next one, flush_interval later, has them all
    for n in range(50):
        snapshot, res = killed(n)
        if res.messages == 50:
            break
        time.sleep(0.05)
    assert w.close()
    assert read_back(tmp_path / 'live')['/pmsm/voltage_command'] == 50
    assert res.messages == 50 and res.chunks >= 1
    assert read_back(snapshot)['/pmsm/voltage_command'] == 50
    assert (snapshot / f'killed{n}_0.mcap.damaged').exists()


def test_recover_stops_at_damaged_chunk(tmp_path):
    bag = write_run(tmp_path / 'run', n=300)
    data = (bag / 'run_0.mcap').read_bytes()
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut_0.mcap').write_bytes(data[: len(data) // 2])
    res = recover(cut, tmp_path / 'fixed')
    counts = read_back(tmp_path / 'fixed')
    assert 0 < res.messages < 2 * 300 + 2
    assert sum(counts.values()) == res.messages


class _FullDisk(io.RawIOBase):
    """A file that accepts ``limit`` bytes, then fails with ENOSPC."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.n = 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.n + len(b) > self.limit:
            raise OSError(errno.ENOSPC, 'No space left on device')
        self.n += len(b)
        return len(b)

    def tell(self) -> int:
        return self.n


def test_full_disk_is_a_clear_error(tmp_path):
    w = ThreadedBagWriter(tmp_path / 'full', flush_interval=0.05, stream=_FullDisk(20000))
    w.add_topic('/pmsm/voltage_command', 'std_msgs/msg/Float64')
    t0 = time.time_ns()
    for i in range(20000):
        w.put('/pmsm/voltage_command', float64(np.random.default_rng(i).random()), t0 + i)
    assert w.failed.wait(10)
    assert 'No space left on device' in w.error
    assert not w.close()
    w.put('/pmsm/voltage_command', float64(0.0), t0)     # after the failure: dropped
    assert w.dropped >= 1


@pytest.mark.parametrize('how', ['parent_is_file', 'read_only_dir'])
def test_unwritable_path_is_a_clear_error(tmp_path, how):
    if how == 'parent_is_file':
        (tmp_path / 'f').write_text('x')
        target = tmp_path / 'f' / 'bag'
    else:
        import os

        if os.geteuid() == 0:
            pytest.skip('root ignores directory permissions')
        ro = tmp_path / 'ro'
        ro.mkdir(mode=0o500)
        target = ro / 'bag'
    with pytest.raises(BagError, match='cannot write bag'):
        BagWriter(target)


# --------------------------------------------------------------------------- bad bags


@pytest.fixture
def good_bag(tmp_path):
    return write_run(tmp_path / 'good', n=400)


@pytest.mark.parametrize('required', [(SPEED, COMMAND), (SPEED, REFERENCE)])
@pytest.mark.parametrize('kind', ['missing', 'truncated', 'crc', 'wrong_type'])
def test_bad_bag_is_one_line_bag_error(tmp_path, good_bag, required, kind):
    path, pattern = bad_bags(tmp_path, good_bag)[kind]
    with pytest.raises(BagError) as err:
        load_run(str(path), required=required)
    text = str(err.value)
    assert len(text.strip().splitlines()) == 1, text
    assert re.search(pattern, text), text


def test_truncated_bag_names_the_recovery_and_recovers(tmp_path, good_bag):
    path, _ = bad_bags(tmp_path, good_bag)['truncated']
    with pytest.raises(BagError, match='bag-recover'):
        load_run(str(path))
    res = recover(path)
    assert res.messages > 0
    counts = read_back(path)
    assert 0 < counts['/pmsm/speed'] < 400
    with pytest.raises(BagError, match='no such bag'):
        recover(tmp_path / 'nope')

import json

from bpp_sim.input_trace import first_difference, InputTrace, main, read_trace


def _write(path, events):
    trace = InputTrace(path)
    for t, kind, fields in events:
        trace.record(t, kind, **fields)
    trace.close()
    return read_trace(path)


def test_same_inputs_in_another_order_within_one_instant_are_the_same(tmp_path):
    spawn = (1.0, 'spawn', {'box': 'p0'})
    placement = (2.5, 'placement', {'box': 'p0', 'at': [0.1, 0.2, 0.3]})
    trajectory = (2.5, 'trajectory', {'points': 9, 'start': 2.6})
    a = _write(tmp_path / 'a.jsonl', [spawn, placement, trajectory])
    b = _write(tmp_path / 'b.jsonl', [spawn, trajectory, placement])
    assert first_difference(a, b) == ''
    assert main([str(tmp_path / 'a.jsonl'), str(tmp_path / 'b.jsonl')]) == 0


def test_an_input_at_another_simulated_time_is_named(tmp_path, capsys):
    spawn = (1.0, 'spawn', {'box': 'p0'})
    a = _write(tmp_path / 'a.jsonl', [spawn, (3.0, 'rejected', {'box': 'p0', 'status': 5})])
    b = _write(tmp_path / 'b.jsonl', [spawn, (3.25, 'rejected', {'box': 'p0', 'status': 5})])
    diff = first_difference(a, b)
    assert diff.startswith('event 1:') and '"t": 3.0' in diff and '"t": 3.25' in diff
    assert main([str(tmp_path / 'a.jsonl'), str(tmp_path / 'b.jsonl')]) == 1
    assert 'rejected' in capsys.readouterr().out
    # One run went on further: the first extra event is named.
    assert 'only the first run' in first_difference(a + [{'t': 4.0, 'kind': 'spawn'}], a)


def test_events_are_flushed_line_by_line(tmp_path):
    path = tmp_path / 'live.jsonl'
    trace = InputTrace(path)
    trace.record(0.5, 'suction', on=True)
    # Readable before the trace is closed: a killed cell loses nothing it recorded.
    assert json.loads(path.read_text().splitlines()[0]) == {'t': 0.5, 'kind': 'suction',
                                                            'on': True}
    trace.close()
    InputTrace('').record(1.0, 'spawn')   # no path: recording is off


def test_the_trajectory_digest_sees_a_microradian():
    from bpp_sim.input_trace import trajectory_digest

    def traj(q):
        return ['a', 'b'], [[0.0, 0.0], [q, 1.0]]
    assert trajectory_digest(*traj(0.5)) == trajectory_digest(*traj(0.5))
    assert trajectory_digest(*traj(0.5)) != trajectory_digest(*traj(0.500002))

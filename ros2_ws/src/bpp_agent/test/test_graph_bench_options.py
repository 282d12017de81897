"""`bpp bench graph`'s options and summary statistics: pure logic, no graph is run."""

import argparse

import pytest

from bpp_agent import graph_bench
from bpp_agent.cli import bench
from bpp_agent.cli.main import main


def test_seeds_parse_as_lists_and_inclusive_ranges_in_order():
    assert graph_bench.parse_seeds('1000101,1000102') == (1_000_101, 1_000_102)
    assert graph_bench.parse_seeds('0-4') == (0, 1, 2, 3, 4)
    assert graph_bench.parse_seeds(' 7, 1000001-1000002 ') == (7, 1_000_001, 1_000_002)


@pytest.mark.parametrize('text, message', [
    ('', 'is not a seed'), ('7,x', "'x' is not a seed"), ('-3', 'is not a seed'),
    ('5-3', 'is empty'), ('1,2,1', 'given twice: 1'), ('1-3,2', 'given twice: 2')])
def test_bad_seeds_name_the_bad_part(text, message):
    with pytest.raises(ValueError, match=message):
        graph_bench.parse_seeds(text)


def test_modes_keep_their_order_and_load_needs_sync():
    assert graph_bench.parse_modes('sync') == ('sync',)
    assert graph_bench.parse_modes('load,max,sync') == graph_bench.MODES
    with pytest.raises(ValueError, match='unknown mode.*fast'):
        graph_bench.parse_modes('sync,fast')
    with pytest.raises(ValueError, match='add sync'):
        graph_bench.parse_modes('max,load')


def test_summary_counts_within_two_points_and_inside_the_direct_spread():
    direct = [[0.60, 0.62, 0.64], [0.50, 0.55, 0.70], [0.60, 0.61, 0.62]]
    graph = [0.64, 0.52, 0.58]   # +0.02 (the limit) / -0.03 / -0.03
    s = graph_bench.spread_summary(graph, direct)
    assert s['sequences'] == 3
    assert s['min'] == pytest.approx(-0.03) and s['max'] == pytest.approx(0.02)
    assert s['median'] == pytest.approx(-0.03)
    assert s['within_points'] == 1          # only the first: a difference of exactly 2 points
    assert s['inside_direct_range'] == 2    # 0.58 is below the third's 0.60
    line = graph_bench.summary_line('sync', s)
    assert 'min -0.030 / median -0.030 / max +0.020' in line
    assert 'within 2 points: 1 of 3' in line and 'min..max: 2 of 3' in line


def test_summary_of_no_completed_run():
    s = graph_bench.spread_summary([], [])
    assert s['sequences'] == 0 and s['median'] is None
    assert 'no graph run completed (2 failed)' in graph_bench.summary_line('sync', s, failed=2)


def test_cli_refuses_bad_graph_options_before_running_anything(capsys):
    assert main(['bench', 'graph', '--seeds', '3-1']) == 2
    assert 'is empty' in capsys.readouterr().err
    assert main(['bench', 'graph', '--modes', 'load']) == 2
    assert 'add sync' in capsys.readouterr().err
    assert main(['bench', 'graph', '--sequences', '0']) == 2
    assert main(['bench', 'graph', '--domain-id', '233']) == 2
    assert 'use 0 to 232' in capsys.readouterr().err
    assert main(['bench', 'graph', '--policy', 'best']) == 2
    assert '--policy best: unknown; choose from' in capsys.readouterr().err
    # Graph flags without the graph section would be ignored: an error instead.
    assert main(['bench', 'core', '--modes', 'sync']) == 2
    assert 'add `graph`' in capsys.readouterr().err
    assert main(['bench', 'core', '--policy', 'dqn']) == 2
    assert 'add `graph`' in capsys.readouterr().err


def test_the_help_names_the_unseen_base_seed():
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    helps = {a.dest: a.help for a in parser._actions}
    assert f'from seed {graph_bench.UNSEEN_SEED0}' in helps['sequences']


def test_node_params_parse_as_yaml_values_per_node():
    assert graph_bench.parse_node_params(['agent_node.corner_push=0.01',
                                          'agent_node.clear_release=false',
                                          'arm_node.touchdown_window=0.1']) == {
        'agent_node': {'corner_push': 0.01, 'clear_release': False},
        'arm_node': {'touchdown_window': 0.1}}


@pytest.mark.parametrize('item, message', [('corner_push=0.01', 'NODE.PARAMETER=VALUE'),
                                           ('agent_node.corner_push', 'NODE.PARAMETER=VALUE'),
                                           ('robot_node.x=1', "no node 'robot_node'")])
def test_bad_node_params_name_the_item(item, message):
    with pytest.raises(ValueError, match=message):
        graph_bench.parse_node_params([item])


def test_direct_figures_are_taken_only_for_the_same_sequences_and_seeds(tmp_path):
    import json

    path = tmp_path / 'earlier.json'
    path.write_text(json.dumps({'graph': {'5': {'boxes': 3, 'direct_physics': [0.5, 0.6],
                                                'physics_seeds': [0, 1]}}}))
    assert graph_bench.direct_from_file(path, [5], [0, 1]) == {5: [0.5, 0.6]}
    with pytest.raises(ValueError, match='no direct-mode figures for sequence 6'):
        graph_bench.direct_from_file(path, [5, 6], [0, 1])
    with pytest.raises(ValueError, match='placement-error seeds'):
        graph_bench.direct_from_file(path, [5], [0, 1, 2])
    assert main(['bench', 'graph', '--seeds', '5', '--physics-seeds', '0,1,2',
                 '--direct-from', str(path)]) == 2


def test_the_arm_twin_releases_as_the_agent_sets_the_arm_up():
    assert graph_bench.direct_physics('env') == {}
    twin = graph_bench.direct_physics('arm', {'agent_node': {'corner_push': 0.01}})
    assert twin['placement_error'] == {'position_sigma': 0.0, 'yaw_sigma': 0.0,
                                       'release_height': 0.01}
    assert twin['corner_push'] == 0.01 and twin['slide_any_side'] is True
    assert graph_bench.direct_physics('arm')['corner_push'] == 0.0
    assert twin['release_clearance'] == 0.004
    assert graph_bench.direct_physics('arm', {'agent_node': {'clear_release': False}})[
        'release_clearance'] is None
    assert graph_bench.direct_physics('arm-jitter')['placement_error']['position_sigma'] == \
        graph_bench.ARM_JITTER > 0
    with pytest.raises(ValueError, match='unknown direct release'):
        graph_bench.direct_physics('exact')


def test_the_graph_runs_as_the_direct_env_s_twin_unless_told_otherwise():
    assert graph_bench.twin_params(None) == {'agent_node': {'robot_packable': False},
                                             'cell_node': {'arm_collisions': False}}
    given = graph_bench.twin_params({'agent_node': {'robot_packable': True, 'corner_push': 0.01},
                                     'arm_node': {'tracking_tolerance': 0.3}})
    assert given['agent_node'] == {'robot_packable': True, 'corner_push': 0.01}
    assert given['cell_node'] == {'arm_collisions': False}
    assert given['arm_node'] == {'tracking_tolerance': 0.3}

"""`bpp pack` and `bpp datasets` end to end through the dispatcher."""

import json

from bpp_agent.cli.main import main


def test_datasets_then_pack_several(tmp_path, capsys):
    assert main(['datasets', 'rs125', '--count', '2', '--length', '40',
                 '--out', str(tmp_path / 'seq')]) == 0
    files = sorted(str(p) for p in (tmp_path / 'seq').glob('*.json'))
    assert len(files) == 2
    out = tmp_path / 'out'
    assert main(['pack', '--sequence', *files, '--policy', 'hm', '--stability', 'stack',
                 '--candidates', 'grid', '--out', str(out)]) == 0
    for f in files:
        rec = json.loads((out / f.split('/')[-1]).read_text())
        assert len(rec['placements']) + len(rec['unplaced']) == 40
        assert rec['policy'] == 'hm'


def test_pack_csv_in_metres(tmp_path):
    src = tmp_path / 'mine.csv'
    src.write_text('# container: 1.2 0.8 0.8\n# unit: m\nid,l,w,h,mass\n'
                   'a,0.4,0.3,0.2,3\nb,0.405,0.3,0.2,2\n')
    assert main(['pack', '--sequence', str(src), '--policy', 'first-fit',
                 '--out', str(tmp_path / 'p.json')]) == 0
    rec = json.loads((tmp_path / 'p.json').read_text())
    assert [p['id'] for p in rec['placements']] == ['a', 'b']
    assert rec['placements'][1]['position'] == [0.4, 0.0, 0.0]


def test_bad_csv_is_exit_2_naming_the_line(tmp_path, capsys):
    src = tmp_path / 'bad.csv'
    src.write_text('# container: 10 10 10\nid,l,w,h\na,1,1,1\nb,1,-1,1\n')
    assert main(['pack', '--sequence', str(src), '--policy', 'dbl',
                 '--out', str(tmp_path / 'o.json')]) == 2
    err = capsys.readouterr().err
    assert 'line 4' in err and 'must be positive' in err
    assert not (tmp_path / 'o.json').exists()


def test_unknown_policy_is_exit_2(tmp_path, capsys):
    src = tmp_path / 's.json'
    src.write_text('{"container": {"size": [10, 10, 10]}, "boxes": [{"id": "a", '
                   '"size": [1, 1, 1]}]}')
    assert main(['pack', '--sequence', str(src), '--policy', 'magic',
                 '--out', str(tmp_path / 'o.json')]) == 2
    assert 'unknown policy' in capsys.readouterr().err


def test_pack_dqn_picks_the_shipped_checkpoint_of_the_containers_grid(tmp_path, capsys):
    src = tmp_path / 'mine.csv'
    src.write_text('# container: 1.2 0.8 0.8\n# unit: m\nid,l,w,h,mass\n'
                   'a,0.4,0.3,0.2,3\nb,0.3,0.3,0.25,2\n')
    assert main(['pack', '--sequence', str(src), '--policy', 'dqn', '--stability', 'com',
                 '--candidates', 'extreme', '--placement-margin', '0.02',
                 '--out', str(tmp_path / 'p.json')]) == 0
    rec = json.loads((tmp_path / 'p.json').read_text())
    assert rec['policy'] == 'dqn' and [p['id'] for p in rec['placements']] == ['a', 'b']
    # A grid no shipped checkpoint reads: a clear error, nothing written.
    odd = tmp_path / 'odd.csv'
    odd.write_text('# container: 0.7 0.3 0.5\n# unit: m\nid,l,w,h\na,0.2,0.2,0.2\n')
    assert main(['pack', '--sequence', str(odd), '--policy', 'dqn',
                 '--out', str(tmp_path / 'o.json')]) == 2
    assert 'no shipped DQN checkpoint was trained for grid 70x30' in capsys.readouterr().err
    assert not (tmp_path / 'o.json').exists()


def test_pack_ppo_with_and_without_its_hole_prior(tmp_path, capsys):
    src = tmp_path / 's.json'
    src.write_text('{"container": {"size": [10, 10, 10]}, "boxes": ['
                   + ', '.join(f'{{"id": "b{i}", "size": [{1 + i % 4}, {2 + i % 3}, 2]}}'
                               for i in range(12)) + ']}')
    for weight in ('0', '0.5'):
        out = tmp_path / f'p{weight}.json'
        assert main(['pack', '--sequence', str(src), '--policy', 'ppo', '--stability', 'stack',
                     '--candidates', 'grid', '--ppo-hole-weight', weight,
                     '--out', str(out)]) == 0
        rec = json.loads(out.read_text())
        assert len(rec['placements']) + len(rec['unplaced']) == 12
    # The flag belongs to ppo; a negative weight is refused by name.
    assert main(['pack', '--sequence', str(src), '--policy', 'dbl', '--ppo-hole-weight', '1',
                 '--out', str(tmp_path / 'o.json')]) == 2
    assert '--ppo-hole-weight is for --policy ppo' in capsys.readouterr().err
    assert main(['pack', '--sequence', str(src), '--policy', 'ppo', '--candidates', 'grid',
                 '--stability', 'stack', '--ppo-hole-weight', '-1',
                 '--out', str(tmp_path / 'o.json')]) == 2
    assert 'hole_weight must be >= 0' in capsys.readouterr().err
    assert not (tmp_path / 'o.json').exists()


def test_pack_support_margin_refuses_a_placement_the_plain_rule_accepts(tmp_path, capsys):
    # A 4-cell slab on a 3-cell box: the plain com rule lets it overhang by one cell, its
    # centre (2) 0.85 cells inside the support's shrunk edge (2.85); a 1-cell margin does not.
    src = tmp_path / 'steps.json'
    src.write_text(json.dumps({'container': {'size': [4, 4, 4]}, 'boxes': [
        {'id': 'a', 'size': [3, 4, 1]}, {'id': 'b', 'size': [4, 4, 1]}]}))
    placed = {}
    for margin in ('0', '1'):
        out = tmp_path / f'm{margin}.json'
        assert main(['pack', '--sequence', str(src), '--policy', 'first-fit', '--stability',
                     'com', '--orientations', 'none', '--candidates', 'grid',
                     '--support-margin', margin, '--out', str(out)]) == 0
        placed[margin] = [p['id'] for p in json.loads(out.read_text())['placements']]
    assert placed == {'0': ['a', 'b'], '1': ['a']}
    assert main(['pack', '--sequence', str(src), '--policy', 'dbl', '--support-margin', '-1',
                 '--out', str(tmp_path / 'bad.json')]) == 2
    assert 'support_margin must be in [0, 100) cells' in capsys.readouterr().err


def test_pack_physics_with_the_arm(tmp_path, capsys):
    src = tmp_path / 'four.csv'
    src.write_text('# container: 1.2 0.8 0.8\n# unit: m\nid,l,w,h\n'
                   'a,0.3,0.2,0.2\nb,0.3,0.25,0.2\nc,0.2,0.2,0.3\nd,0.4,0.3,0.15\n')
    assert main(['pack', '--sequence', str(src), '--policy', 'dbl', '--stability', 'com',
                 '--env', 'physics', '--arm', '--out', str(tmp_path / 'p.json')]) == 0
    rec = json.loads((tmp_path / 'p.json').read_text())
    assert rec['physics']['mode'] == 'arm' and rec['physics']['arm_contacts'] == []
    accounted = [p['id'] for p in rec['placements']] + rec['unplaced'] + rec['arm_failed'] + \
        [b['id'] for b in rec['toppled'] + rec['fallen']]
    assert sorted(accounted) == ['a', 'b', 'c', 'd']
    assert len(rec['placements']) == 4
    # The arm is the physics env's: refused elsewhere, with the reason.
    assert main(['pack', '--sequence', str(src), '--policy', 'dbl', '--arm',
                 '--out', str(tmp_path / 'q.json')]) == 2
    assert '--arm is for --env physics' in capsys.readouterr().err

"""Benchmarks as the literature runs them: presets, CDRL's test-set format, checkpoints chosen
by what they were trained for, and placements that hold under CDRL's rule."""

import json
import re

import pytest
import torch

from bpp_agent.cli.main import main


def _cdrl_file(path, sequences):
    torch.save(sequences, path)
    return path


# Two CUT-like sequences in CDRL's format, the first padded with end markers.
MINI = [[[2, 3, 4], [5, 5, 5], [4, 2, 3], [3, 3, 2], [10, 10, 10], [10, 10, 10]],
        [[2, 2, 2], [3, 4, 5], [5, 2, 4], [2, 5, 3], [4, 4, 4]]]


def test_import_cdrl_drops_the_end_markers(tmp_path, capsys):
    src = _cdrl_file(tmp_path / 'cut_2.pt', MINI)
    assert main(['datasets', 'import-cdrl', str(src), '--out', str(tmp_path / 'seq')]) == 0
    files = sorted((tmp_path / 'seq').glob('*.json'))
    assert [f.name for f in files] == ['cut_2-00000.json', 'cut_2-00001.json']
    first = json.loads(files[0].read_text())
    assert first['container']['size'] == [10, 10, 10]
    assert [b['size'] for b in first['boxes']] == MINI[0][:4]
    assert len(json.loads(files[1].read_text())['boxes']) == 5
    assert 'wrote 2 sequence(s) of 4-5 boxes' in capsys.readouterr().out


def test_import_cdrl_refuses_bad_files(tmp_path, capsys):
    bad = _cdrl_file(tmp_path / 'bad.pt', [[[2, 3, 4], [2, 3]]])
    assert main(['datasets', 'import-cdrl', str(bad), '--out', str(tmp_path / 'o')]) == 2
    assert 'sequence 0 item 1: expected [x, y, z]' in capsys.readouterr().err
    big = _cdrl_file(tmp_path / 'big.pt', [[[2, 3, 11]]])
    assert main(['datasets', 'import-cdrl', str(big), '--out', str(tmp_path / 'o')]) == 2
    assert 'sequence 0' in capsys.readouterr().err
    # Not plain data: an arbitrary pickle is never unpickled.
    torch.save({'x': _NotData()}, tmp_path / 'obj.pt')
    assert main(['datasets', 'import-cdrl', str(tmp_path / 'obj.pt'),
                 '--out', str(tmp_path / 'o')]) == 2
    assert 'readable as plain data' in capsys.readouterr().err
    assert main(['datasets', 'import-cdrl', '--out', str(tmp_path / 'o')]) == 2
    assert not (tmp_path / 'o').exists()


class _NotData:
    pass


def _cdrl_accepts(hm, x, y, dx, dy):
    """CDRL's rule, written out cell by cell (independent of bpp_sim.packing.stability):
    the box rests on the highest cell under it; f = share of footprint cells at that height,
    k = footprint corners at it."""
    cells = [hm[i][j] for i in range(x, x + dx) for j in range(y, y + dy)]
    top = max(cells)
    if top == 0:
        return top, True
    f = sum(1 for c in cells if c == top) / len(cells)
    k = sum(1 for i, j in ((x, y), (x + dx - 1, y), (x, y + dy - 1), (x + dx - 1, y + dy - 1))
            if hm[i][j] == top)
    return top, f > 0.95 or (k == 3 and f > 0.85) or (k == 4 and f > 0.5)


def _check_placements(record):
    length, width, height = record['container']['size']
    hm = [[0] * width for _ in range(length)]
    for p in record['placements']:
        (x, y, z), (dx, dy, dz) = p['position'], p['size']
        assert 0 <= x and x + dx <= length and 0 <= y and y + dy <= width, p
        top, ok = _cdrl_accepts(hm, x, y, dx, dy)
        assert z == top and ok and z + dz <= height, p
        for i in range(x, x + dx):
            for j in range(y, y + dy):
                hm[i][j] = z + dz


@pytest.mark.parametrize('policy', ['dbl', 'random', 'first-fit', 'hm'])
def test_every_placement_under_cdrl_satisfies_cdrls_rule(tmp_path, policy):
    seq = tmp_path / 'seq'
    _cdrl_file(tmp_path / 'mini.pt', MINI)
    assert main(['datasets', 'import-cdrl', str(tmp_path / 'mini.pt'), '--out', str(seq)]) == 0
    for name in ('cut-2', 'cut-1', 'aaai-rs'):
        assert main(['datasets', name, '--count', '3', '--seed', '7', '--out', str(seq)]) == 0
    files = sorted(str(p) for p in seq.glob('*.json'))
    out = tmp_path / 'out'
    assert main(['pack', '--benchmark', 'cdrl-cut2', '--sequence', *files, '--policy', policy,
                 '--out', str(out)]) == 0
    # rs125 has one-cell edges (the corner cells coincide) and yaw; same rule by flag.
    assert main(['datasets', 'rs125', '--count', '3', '--out', str(tmp_path / 'rs')]) == 0
    rs = sorted(str(p) for p in (tmp_path / 'rs').glob('*.json'))
    assert main(['pack', '--stability', 'cdrl', '--candidates', 'grid', '--sequence', *rs,
                 '--policy', policy, '--out', str(tmp_path / 'out_rs')]) == 0
    records = [json.loads(p.read_text()) for d in ('out', 'out_rs')
               for p in (tmp_path / d).glob('*.json')]
    assert len(records) == len(files) + len(rs)
    assert sum(len(r['placements']) for r in records) > 100
    for record in records:
        _check_placements(record)


def test_pack_summary_and_eval_table_agree(tmp_path, capsys):
    seq = tmp_path / 'seq'
    assert main(['datasets', 'cut-2', '--count', '6', '--out', str(seq)]) == 0
    files = sorted(str(p) for p in seq.glob('*.json'))
    assert main(['pack', '--benchmark', 'cdrl-cut2', '--sequence', *files, '--policy', 'dbl',
                 '--out', str(tmp_path / 'p')]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    got = re.fullmatch(r'summary: 6 sequences, utilization % mean \+- s\.e\. (\S+ \+- \S+), '
                       r'min / median / max (\S+ / \S+ / \S+)', line)
    assert got, line
    assert main(['eval', '--benchmark', 'cdrl-cut2', '--sequence', str(seq), '--policy', 'dbl',
                 '--out', str(tmp_path / 'e')]) == 0
    table = (tmp_path / 'e' / 'eval.md').read_text()
    assert f'| dbl | cdrl | {got[1]} |' in table and f'| {got[2]} |' in table
    assert 'published: CDRL (AAAI 2021), no rotation* | cdrl | 66.9' in table
    rec = json.loads((tmp_path / 'p' / 'cut-2-00000.json').read_text())
    assert rec['decision_ms']['median'] >= rec['policy_ms']['median'] > 0


def test_preset_flags_contradicting_it_are_errors(tmp_path, capsys):
    seq = tmp_path / 'seq'
    assert main(['datasets', 'cut-2', '--count', '1', '--out', str(seq)]) == 0
    files = [str(p) for p in seq.glob('*.json')]
    out = str(tmp_path / 'o')
    assert main(['pack', '--benchmark', 'cdrl-cut2', '--orientations', 'yaw', '--sequence',
                 *files, '--policy', 'dbl', '--out', out]) == 2
    err = capsys.readouterr().err
    assert '--orientations yaw contradicts --benchmark cdrl-cut2' in err
    assert 'sets --orientations none' in err
    # Agreeing flags are fine, aliases included; the container is the preset's.
    assert main(['pack', '--benchmark', 'pct-setting1', '--stability', 'pct', '--sequence',
                 *files, '--policy', 'dbl', '--out', out]) == 0
    metric = tmp_path / 'm.csv'
    metric.write_text('# container: 1.2 0.8 0.8\n# unit: m\nid,l,w,h\na,0.4,0.3,0.2\n')
    assert main(['pack', '--benchmark', 'cdrl-rs', '--sequence', str(metric), '--policy',
                 'dbl', '--out', out]) == 2
    assert "is not --benchmark cdrl-rs's 10 x 10 x 10 cells" in capsys.readouterr().err
    assert main(['eval', '--benchmark', 'cdrl-cut2', '--dataset', 'cut-1', '--policy', 'dbl',
                 '--out', out]) == 2
    assert '--dataset cut-1 contradicts --benchmark cdrl-cut2' in capsys.readouterr().err


def test_checkpoint_is_chosen_by_what_it_was_trained_for(tmp_path, capsys):
    from bpp_agent.policy import CheckpointError, resolve_checkpoint

    def name(*args, **kw):
        return resolve_checkpoint(*args, **kw).rsplit('/', 1)[-1]

    assert name('ppo', None, (10, 10), 'stack', 'none', 'grid') == 'ppo_map_cut2.pt'
    assert name('ppo', None, (10, 10), 'pct', 'yaw', 'grid') == 'ppo_cand_rs125_setting1.pt'
    assert name('dqn', None, (10, 10), 'stack', 'yaw', 'corners') == 'dqn_rs125_setting1.pt'
    assert name('dqn', None, (120, 80), 'com', 'yaw', 'extreme') == 'dqn_metric_cut.pt'
    assert name('ppo', None, (120, 80), 'com', 'yaw', 'extreme') == 'ppo_cand_metric_cut.pt'
    assert name('ppo', None, (10, 10)) == 'ppo_cand_rs125_setting1.pt'  # unconstrained
    assert name('ppo', None, (10, 10), 'cdrl', 'none', 'grid') == 'ppo_cand_cut2_cdrl.pt'
    with pytest.raises(CheckpointError) as exc:
        resolve_checkpoint('ppo', None, (10, 10), 'flat', 'none', 'grid')
    msg = str(exc.value)
    assert 'no shipped PPO checkpoint was trained for grid 10x10, rule flat' in msg
    assert 'ppo_map_cut2.pt (grid 10x10, rule stack, orientations none, candidates grid' in msg
    assert '--stability stack --orientations none --candidates grid' in msg
    assert '--benchmark pct-setting1' in msg and '--benchmark cdrl-cut2' in msg
    assert '--allow-mismatch' in msg
    # Allowed to differ: the shipped one that differs least (here only by the rule), the
    # first listed of those.
    assert name('ppo', None, (10, 10), 'flat', 'none', 'grid',
                allow_mismatch=True) == 'ppo_map_cut2.pt'
    # An explicit checkpoint trained otherwise: an error unless allowed.
    cut2 = resolve_checkpoint('ppo', None, (10, 10), 'stack', 'none', 'grid')
    with pytest.raises(CheckpointError, match=r'rule: trained stack, asked cdrl.*'
                                              r'--allow-mismatch runs it anyway'):
        resolve_checkpoint('ppo', cut2, (10, 10), 'cdrl', 'none', 'grid')
    assert resolve_checkpoint('ppo', cut2, (10, 10), 'cdrl', 'none', 'grid',
                              allow_mismatch=True) == cut2
    # What it can never run: another grid, or more orientations than its actor has.
    with pytest.raises(CheckpointError, match='grid: trained 10x10, asked 120x80'):
        resolve_checkpoint('ppo', cut2, (120, 80), allow_mismatch=True)
    with pytest.raises(CheckpointError, match='the actor knows none only, asked yaw'):
        resolve_checkpoint('ppo', cut2, (10, 10), 'stack', 'yaw', 'grid', allow_mismatch=True)
    with pytest.raises(CheckpointError, match='no shipped PPO checkpoint was trained for '
                                              'grid 60x40'):
        resolve_checkpoint('ppo', None, (60, 40), 'com', 'yaw', 'extreme')
    # The candidate-set actor reads any grid: allowed, it runs on another container.
    assert name('ppo', None, (60, 40), 'com', 'yaw', 'extreme',
                allow_mismatch=True) == 'ppo_cand_metric_cut.pt'
    with pytest.raises(FileNotFoundError, match='missing.pt does not exist'):
        resolve_checkpoint('dqn', str(tmp_path / 'missing.pt'), (10, 10))
    with pytest.raises(ValueError, match="policy 'dbl' loads no checkpoint"):
        resolve_checkpoint('dbl', None, (10, 10))


def test_the_cell_runs_its_learnt_policy_or_says_why_not(capsys):
    from bpp_agent.cli import CommandError
    from bpp_agent.cli.demo import choose_policy
    from bpp_agent.policy import CELL_POLICY, CheckpointError, policy_for_setting

    cell = {'rule': 'com', 'orientations': 'yaw', 'candidates': 'extreme'}
    name, path, note = policy_for_setting(CELL_POLICY, None, (120, 80), fallback='dbl', **cell)
    assert (name, path.rsplit('/', 1)[-1], note) == ('ppo', 'ppo_cand_metric_cut.pt', '')
    # Another container: the fallback runs, and the note says why.
    name, path, note = policy_for_setting('ppo', None, (60, 40), fallback='dbl', **cell)
    assert (name, path) == ('dbl', '') and 'no shipped ppo checkpoint fits' in note
    assert 'grid 60x40' in note and note.endswith('running dbl')
    with pytest.raises(CheckpointError, match='grid 60x40'):
        policy_for_setting('ppo', None, (60, 40), **cell)
    # A checkpoint the user named that does not fit is an error, fallback or not.
    shipped = policy_for_setting('ppo', None, (120, 80), **cell)[1]
    with pytest.raises(CheckpointError, match='rule: trained com, asked stack'):
        policy_for_setting('ppo', shipped, (120, 80), fallback='dbl', rule='stack',
                           orientations='yaw', candidates='extreme')
    with pytest.raises(ValueError, match="fallback policy 'dqn' loads a checkpoint too"):
        policy_for_setting('ppo', None, (60, 40), fallback='dqn', **cell)
    assert policy_for_setting('hm', None, (60, 40), fallback='dbl') == ('hm', '', '')
    # bpp demo: the learnt policy by default; asked for by name, no silent fallback.
    capsys.readouterr()
    assert choose_policy(None, '', (120, 80))[0] == 'ppo'
    assert 'demo: ppo checkpoint' in capsys.readouterr().out
    assert choose_policy(None, '', (60, 40)) == ('dbl', '')
    assert 'running dbl' in capsys.readouterr().out
    with pytest.raises(CommandError, match='no shipped PPO checkpoint was trained for grid 60x40'):
        choose_policy('ppo', '', (60, 40))
    assert choose_policy('dqn', '', (120, 80))[1].endswith('dqn_metric_cut.pt')


def test_pack_and_eval_say_which_checkpoint_runs(tmp_path, capsys):
    _cdrl_file(tmp_path / 'cut_2.pt', MINI)
    seq = tmp_path / 'seq'
    assert main(['datasets', 'import-cdrl', str(tmp_path / 'cut_2.pt'), '--out', str(seq)]) == 0
    files = sorted(str(p) for p in seq.glob('*.json'))
    out = str(tmp_path / 'p')
    capsys.readouterr()
    # The old trap: ppo without --checkpoint under no rotation took the yaw checkpoint.
    assert main(['pack', '--sequence', *files, '--policy', 'ppo', '--stability', 'stack',
                 '--orientations', 'none', '--candidates', 'grid', '--out', out]) == 0
    assert re.search(r'ppo: checkpoint \S+/ppo_map_cut2\.pt\n', capsys.readouterr().out)
    # CDRL's own setting has an agent trained under its rule.
    assert main(['pack', '--benchmark', 'cdrl-cut2', '--sequence', *files, '--policy', 'ppo',
                 '--out', out]) == 0
    assert re.search(r'ppo: checkpoint \S+/ppo_cand_cut2_cdrl\.pt\n', capsys.readouterr().out)
    flat = ['--stability', 'flat', '--orientations', 'none', '--candidates', 'grid']
    assert main(['pack', *flat, '--sequence', *files, '--policy', 'ppo', '--out', out]) == 2
    assert 'no shipped PPO checkpoint was trained for' in capsys.readouterr().err
    assert main(['eval', *flat, '--sequence', str(seq), '--policy', 'dbl', 'ppo',
                 '--allow-mismatch', '--out', str(tmp_path / 'e')]) == 0
    assert 'not trained for this setting: rule: trained stack, asked flat' in \
        capsys.readouterr().out
    table = (tmp_path / 'e' / 'eval.md').read_text()
    assert '| ppo (ppo_map_cut2.pt) | flat (checkpoint trained otherwise: rule: trained ' \
           'stack, asked flat) |' in table
    # Without --allow-mismatch the learnt row says why it did not run, the rest runs.
    assert main(['eval', *flat, '--sequence', str(seq), '--policy', 'dbl', 'ppo', '--out',
                 str(tmp_path / 'e2')]) == 0
    table = (tmp_path / 'e2' / 'eval.md').read_text()
    assert '| ppo | | n/a (no shipped PPO checkpoint was trained for' in table
    assert '| dbl | flat |' in table

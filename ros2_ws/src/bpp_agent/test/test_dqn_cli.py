"""bpp train / eval / plot: user errors are clear, a tiny eval writes its table, plot draws."""

from pathlib import Path

import yaml

from bpp_agent.cli.main import main


def test_train_rejects_a_bad_config(tmp_path, capsys):
    cfg = tmp_path / 'bad.yaml'
    cfg.write_text('train:\n  bogus: 1\n')
    assert main(['train', '--config', str(cfg), '--out', str(tmp_path / 'run')]) == 2
    assert 'train.bogus' in capsys.readouterr().err
    assert main(['train', '--config', str(tmp_path / 'none.yaml'), '--out', 'x']) == 2


def test_train_seed_and_steps_override_the_config(tmp_path):
    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text('network:\n  hidden: [16]\n'
                   'train:\n  seed: 1\n  total_steps: 1000\n  num_envs: 1\n'
                   '  async_envs: false\n  learning_starts: 8\n  batch_size: 8\n'
                   '  buffer_size: 64\n')
    run = tmp_path / 'run'
    assert main(['train', '--config', str(cfg), '--out', str(run), '--seed', '7',
                 '--steps', '24', '--no-progress']) == 0
    written = yaml.safe_load((run / 'config.yaml').read_text())
    assert written['train']['seed'] == 7 and written['train']['total_steps'] == 24
    assert (run / 'latest.pt').is_file()


def test_eval_rejects_unknown_names(tmp_path, capsys):
    assert main(['eval', '--policy', 'magic', '--out', str(tmp_path)]) == 2
    assert 'unknown policy magic' in capsys.readouterr().err
    assert main(['eval', '--policy', 'dbl', '--dataset', 'nope', '--out', str(tmp_path)]) == 2
    assert 'unknown dataset nope' in capsys.readouterr().err


def test_eval_writes_table_and_histogram_and_merges(tmp_path):
    first, second = tmp_path / 'a', tmp_path / 'b'
    args = ['eval', '--dataset', 'rs125', '--sequences', '3', '--stability', 'flat']
    assert main([*args, '--policy', 'random', '--out', str(first)]) == 0
    assert main([*args, '--policy', 'dbl', '--include', str(first), '--out', str(second)]) == 0
    table = (second / 'eval.md').read_text()
    assert '| dbl |' in table and '| random |' in table and 'published: PCT' in table
    assert (second / 'eval.png').stat().st_size > 0


def test_plot_draws_a_learning_curve(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    rows = ['global_step,episode,wall_s,epsilon,utilization,items,rolling_utilization,'
            'loss,q_mean'] + [f'{i * 20},{i},{i * 3.0},0.5,0.5,20,{0.4 + i / 100},0.1,1.0'
                              for i in range(1, 30)]
    (run / 'train.csv').write_text('\n'.join(rows) + '\n')
    png = tmp_path / 'curve.png'
    assert main(['plot', f'paper={run}', '--out', str(png)]) == 0
    assert Path(png).stat().st_size > 1000
    assert main(['plot', str(tmp_path / 'missing'), '--out', str(png)]) == 2

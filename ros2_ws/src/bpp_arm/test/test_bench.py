"""bench(quick=True): the figures exist and every placement of the sample is planned, in the
one-container cell and in the two-container one (per container and over all)."""

from bpp_arm.bench import bench, ik_coverage, random_placements
from bpp_arm.layout import CellLayout
from bpp_arm.planning import PickPlaceConfig


def test_quick_bench_reports_every_figure(capsys):
    results = bench(quick=True)
    cycles = results['cycles']
    assert cycles['planned'] == 20 and cycles['failed'] == 0
    assert 0 < cycles['cycle_time_s']['min'] <= cycles['cycle_time_s']['max']
    assert cycles['planning_time_ms']['median'] > 0
    assert 0.9 < results['ik_coverage']['coverage'] <= 1.0
    checked = results['cycles_checked']
    assert checked['planned'] + checked['failed'] == 20
    assert checked['planning_cpu_ms']['median'] > 0
    cf = results['collision_free_coverage']
    assert 0.5 < cf['coverage'] <= 1.0
    # Refusals name a link and an obstacle.
    for why in cf['per_container'][0]['refused_by']:
        assert ' / ' in why
    out = capsys.readouterr().out
    assert 'cycle time s' in out and 'collision-free coverage' in out


def test_placements_fit_the_container():
    layout = CellLayout()
    for centre, h, _yaw, floor, _size in random_placements(layout, 50, seed=3):
        assert 0 <= floor and floor + h <= layout.container_size[2] + 1e-9
        assert 0 < centre[0] < layout.container_size[0]
        assert 0 < centre[1] < layout.container_size[1]


def test_coverage_drops_for_a_far_container():
    far = CellLayout(container_poses=[(-0.6, 0.9, -0.85, 0.0)])
    config = PickPlaceConfig(tcp_offset=far.tcp_offset)
    assert ik_coverage(far, config)['coverage'] < ik_coverage(CellLayout(), config)['coverage']


def test_quick_bench_of_two_containers_reports_each(capsys):
    results = bench(quick=True, n_containers=2)
    cycles = results['cycles']
    assert cycles['planned'] == 40 and cycles['failed'] == 0
    assert [c['planned'] for c in cycles['per_container']] == [20, 20]
    ik = results['ik_coverage']
    assert len(ik['per_container']) == 2
    assert ik['poses'] == sum(c['poses'] for c in ik['per_container'])
    # The mirror reaches as much as container 0, on the ready pose's IK branch too.
    for c in ik['per_container']:
        assert c['coverage'] > 0.99 and c['ready_branch_coverage'] > 0.99
    out = capsys.readouterr().out
    assert 'container 1' in out and 'all containers' in out
    assert len(results['collision_free_coverage']['per_container']) == 2

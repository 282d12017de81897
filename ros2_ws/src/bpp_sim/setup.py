from glob import glob

from setuptools import find_packages, setup

package_name = 'bpp_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bpp cell maintainers',
    maintainer_email='maintainers@bpp-cell.dev',
    description=(
        'Conveyor and box spawning, the PyBullet packing cell (UR10, containers, depth '
        'camera) and the packing environments (structured heightmap and physics, '
        'Gymnasium API).'
    ),
    license='Apache-2.0',
    # colcon runs pytest only when it finds a 'test' extra (tests_require is ignored).
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [
            'conveyor_node = bpp_sim.conveyor_node:main',
            'cell_node = bpp_sim.cell_node:main',
        ],
    },
)

from glob import glob

from setuptools import find_packages, setup

package_name = 'bpp_agent'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/checkpoints', glob('checkpoints/*.pt')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bpp cell maintainers',
    maintainer_email='maintainers@bpp-cell.dev',
    description=(
        'The placement agents of the bpp cell (DQN and position-map PPO): training, evaluation, '
        'baseline heuristics, the bpp command line and the agent node.'
    ),
    license='Apache-2.0',
    # colcon runs pytest only when it finds a 'test' extra (tests_require is ignored).
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [
            'agent_node = bpp_agent.agent_node:main',
            'bpp = bpp_agent.cli.main:main',
        ],
    },
)

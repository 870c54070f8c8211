"""Build script for the formation_keeper ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'formation_keeper'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'pyyaml', 'matplotlib', 'mcap'],
    zip_safe=True,
    maintainer='formation_keeper maintainers',
    maintainer_email='maintainers@formation-keeper.org',
    description='Range-only formation keeping (Cao and Morse, ECC 2007) for ROS 2 Jazzy.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'supervisor = formation_keeper.nodes.supervisor:main',
            'supervisor_lifecycle = formation_keeper.nodes.supervisor_lifecycle:main',
            'neighbor_sim = formation_keeper.nodes.neighbor_sim:main',
            'formation_sim = formation_keeper.nodes.formation_sim:main',
            'recorder = formation_keeper.nodes.recorder:main',
            'range_adapter = formation_keeper.nodes.range_adapter:main',
            'formation-keeper = formation_keeper.cli:main',
        ],
    },
)

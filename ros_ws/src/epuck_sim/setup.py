from glob import glob

from setuptools import find_packages, setup

package_name = 'epuck_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ami-swarm maintainers',
    maintainer_email='maintainers@ami-swarm.dev',
    description='PyBullet e-puck2 swarm simulator and the rendezvous task.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'scripted_rollout = epuck_sim.scripted_rollout:main',
            'sim = epuck_sim.entry:sim',
        ],
    },
)

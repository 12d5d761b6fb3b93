import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'exo_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'config'), glob('../../config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='EXO-UL8 stack maintainers',
    maintainer_email='exo-ul8-stack@users.noreply.github.com',
    description='Bringup of one EXO-UL8-class arm.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'composed_arm = exo_bringup.composed:main',
        ],
    },
)

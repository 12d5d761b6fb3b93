import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'exo_description'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed', 'urdf/*.urdf']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'urdf'), glob(os.path.join(package_name, 'urdf', '*.urdf'))),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='EXO-UL8 stack maintainers',
    maintainer_email='exo-ul8-stack@users.noreply.github.com',
    description='URDF of an EXO-UL8-class upper-limb exoskeleton arm (right and mirrored left).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)

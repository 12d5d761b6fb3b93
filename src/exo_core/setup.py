from setuptools import find_packages, setup

package_name = 'exo_core'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='EXO-UL8 stack maintainers',
    maintainer_email='exo-ul8-stack@users.noreply.github.com',
    description='What every layer of the EXO-UL8 stack shares: names, topics and their QoS, '
                'one parameter table shape, the nodes\' main loop and clean stops.',
    license='Apache-2.0',
)

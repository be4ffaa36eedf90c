"""pip-installable ROS-free core of fjr: the model, simulator and control law.

    pip install .          # fjr_common, fjr_plant, fjr_control without their ROS modules

The ROS 2 package (nodes, messages) is built with colcon from package.xml and
CMakeLists.txt; this file is for people who only want the model, the simulator,
the law and the offline tools (fjr-sim, fjr-figures, fjr-report, fjr-identify). test/test_build.py installs it
into a folder and checks that exactly this is there.
"""

from setuptools import setup
from setuptools.command.build_py import build_py

# Modules that import rclpy or ROS messages: built by colcon only, never by pip.
ROS_MODULES = {"fjr_common.ros_params", "fjr_common.rt_loop", "fjr_common.diagnostics", "fjr_common.managed",
               "fjr_plant.plant_node", "fjr_control.controller_node", "fjr_control.recorder_node",
               "fjr_control.demo",
               "fjr_common.ros_cli", "fjr_common.param_cli", "fjr_common.lifecycle_cli"}


class BuildCore(build_py):
    """build_py without ROS_MODULES."""

    def find_package_modules(self, package, package_dir):
        return [m for m in super().find_package_modules(package, package_dir) if f"{m[0]}.{m[1]}" not in ROS_MODULES]


if __name__ == "__main__":                  # importable: test_build.py reads ROS_MODULES
    from fjr_common.extras import EXTRAS    # ROS-free, imports only importlib
    setup(
        name="fjr",
        version="0.3.0",
        description="Smooth sliding-mode motion/force control of a constrained flexible-joint robot",
        license="Apache-2.0",
        python_requires=">=3.10",
        packages=["fjr_common", "fjr_plant", "fjr_control"],
        cmdclass={"build_py": BuildCore},
        install_requires=["numpy>=2.0", "scipy>=1.13", "casadi>=3.6", "pyyaml>=6.0",
                          # the bags of fjr-report and fjr-identify (fjr_control/bag.py): small, pure Python
                          "mcap>=1.2", "mcap-ros2-support>=0.5"],
        # the optional modules of the offline tools (fjr_common/extras.py: fjr-figures, fjr-sim --rrd, the .rrd)
        extras_require={extra: sorted(dists.values()) for extra, dists in EXTRAS.items()},
        entry_points={"console_scripts": [
            "fjr-sim = fjr_control.sim:main",
            "fjr-figures = fjr_control.figures:main",
            "fjr-identify = fjr_control.identify:main",
            "fjr-report = fjr_control.report:main",
        ]},
    )

"""ament_python package of the whole stack (colcon builds it; pip installs it editable)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "legged_density_planner"
STAGES = ["legged_density_planner", "body_planner", "centroidal_nmpc", "wbc_qp", "mujoco_bridge", "state_estimator",
          "obstacle_mapper"]
# numba's on-disk cache of the kernels (README "Kernels"), as `make deps` warmed it in this
# tree: an install copies the sources with their stamps (mtime, size), so its nodes load
# the machine code instead of compiling it at their first start (numba compiles anew for
# another CPU, numba version or a changed source). None in a tree not warmed yet.
KERNEL_PACKAGES = ["wbc_qp", "state_estimator", "centroidal_nmpc", "legged_density_planner.planning",
                   "legged_density_planner.common", "obstacle_mapper", "mujoco_bridge", "body_planner"]
NUMBA_CACHE = ["__pycache__/*.nbi", "__pycache__/*.nbc"]
# Optional: legged-nav sweep --scheduler (a Dask cluster); requirements.txt names it, make deps installs it.
EXTRAS = {"sweep": ["dask[distributed]>=2024.1,<2028"]}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[f"{p}*" for p in STAGES]),
    package_data={package: NUMBA_CACHE for package in KERNEL_PACKAGES},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*")),
    ],
    install_requires=["setuptools"],
    extras_require=EXTRAS,
    zip_safe=True,
    maintainer="legged_density_planner developers",
    maintainer_email="dev@legged-density-planner.invalid",
    description="Density-function planning and NMPC locomotion for the Unitree Go1 on MuJoCo (ROS 2 Jazzy)",
    license="BSD-3-Clause",
    entry_points={
        "console_scripts": [
            "density_planner_node = legged_density_planner.planning.planner_node:main",
            "mujoco_bridge_node = mujoco_bridge.bridge_node:main",
            "stand_node = mujoco_bridge.stand_node:main",
            "body_planner_node = body_planner.body_planner_node:main",
            "centroidal_nmpc_node = centroidal_nmpc.nmpc_node:main",
            "wbc_node = wbc_qp.wbc_node:main",
            "state_estimator_node = state_estimator.estimator_node:main",
            "obstacle_mapper_node = obstacle_mapper.mapper_node:main",
            "bag_recorder_node = legged_density_planner.stack.recorder_node:main",
            "control_loop_node = legged_density_planner.stack.control_loop:main",
            "legged-nav = legged_density_planner.stack.cli:main",
        ],
    },
)

"""The Baxter right arm: Pinocchio model, dynamics with joint damping, limits."""

from teleop.robot.arm import ARM_JOINTS, ArmModel, load_arm
from teleop.robot.urdf import baxter_urdf_path, package_share_dir

__all__ = ["ARM_JOINTS", "ArmModel", "load_arm", "baxter_urdf_path", "package_share_dir"]

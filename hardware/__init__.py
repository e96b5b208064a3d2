"""Robot drivers (installed as ``eyerl.hardware``): eye gimbal motors, arm, gripper, fakes.

Layers, bottom up: :mod:`~eyerl.hardware.codec` (commands, replies, the codec interface) and
:mod:`~eyerl.hardware.lk_tech` (LK-TECH codecs for CAN and RS-485);
:mod:`~eyerl.hardware.transports` (python-can / pyserial transports, request-reply link);
:mod:`~eyerl.hardware.gimbal` (the safe azimuth/elevation gimbal);
:mod:`~eyerl.hardware.arm`, :mod:`~eyerl.hardware.follower` (UR arm, action-chunk follower);
:mod:`~eyerl.hardware.robotiq` (gripper). Fakes with the same interfaces:
:mod:`~eyerl.hardware.motor_sim`, :class:`FakeArm`, :mod:`~eyerl.hardware.fake_robotiq`.
"""

from .arm import ArmBackend, FakeArm, URArm, URArmConfig
from .camera import CameraError, CameraStream, Checkerboard, FakeCamera, calibrate_fisheye
from .codec import (
    CanCodec,
    CanFrame,
    ChecksumError,
    FrameError,
    HeaderError,
    LengthError,
    MotorCodec,
    SerialCodec,
    UnknownCommandError,
)
from .eye_controller import EyeController, EyeControllerConfig
from .fake_robotiq import FakeGripperConfig, FakeRobotiqServer
from .follower import ChunkFollower, ChunkFollowerConfig, FollowerStep
from .gimbal import AxisConfig, Gimbal, GimbalConfig, GimbalFault
from .lk_tech import LKCanCodec, LKSerialCodec
from .motor_model import MotorModel, SimMotorConfig
from .motor_sim import Fault, SimulatedMotors
from .robotiq import RobotiqError, RobotiqGripper
from .servo_loop import ServoFault, ServoLoop
from .transports import (
    CanTransport,
    LinkError,
    MotorLink,
    ReplyTimeout,
    SerialTransport,
    TransportError,
)

__all__ = [
    "ArmBackend",
    "AxisConfig",
    "CameraError",
    "CameraStream",
    "CanCodec",
    "CanFrame",
    "CanTransport",
    "Checkerboard",
    "ChecksumError",
    "ChunkFollower",
    "ChunkFollowerConfig",
    "EyeController",
    "EyeControllerConfig",
    "FakeArm",
    "FakeCamera",
    "FakeGripperConfig",
    "FakeRobotiqServer",
    "Fault",
    "FollowerStep",
    "FrameError",
    "Gimbal",
    "GimbalConfig",
    "GimbalFault",
    "HeaderError",
    "LKCanCodec",
    "LKSerialCodec",
    "LengthError",
    "LinkError",
    "MotorCodec",
    "MotorLink",
    "MotorModel",
    "ReplyTimeout",
    "RobotiqError",
    "RobotiqGripper",
    "SerialCodec",
    "SerialTransport",
    "ServoFault",
    "ServoLoop",
    "SimMotorConfig",
    "SimulatedMotors",
    "TransportError",
    "URArm",
    "URArmConfig",
    "UnknownCommandError",
    "calibrate_fisheye",
]

"""Device simulators (Modbus TCP servers on loopback) for the demo, the tests and the benchmarks."""

from tools.sim.conveyor import ConveyorSim
from tools.sim.hc10 import Hc10Sim
from tools.sim.server import SimServer

__all__ = ["ConveyorSim", "Hc10Sim", "SimServer"]

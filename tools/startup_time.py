"""Time of the first fmi2Instantiate + initialization of each FMU, in a fresh process each.

    python tools/startup_time.py dist/*.fmu

fmpy's FMU2Slave in this interpreter (Python host): extract apart, then instantiate, set up
the experiment, enter and exit initialization mode (tables loaded, the start equilibrium
solved). Prints seconds per FMU.
"""

import subprocess
import sys
import time

CHILD = """
import sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
folder = extract(path)
md = read_model_description(path)
t0 = time.perf_counter()
slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="startup")
slave.instantiate()
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
print(f"{time.perf_counter() - t0:.3f}")
slave.terminate()
slave.freeInstance()
"""


def main(paths):
    for path in paths:
        seconds = subprocess.run([sys.executable, "-c", CHILD, path], check=True, capture_output=True,
                                 text=True).stdout.strip().splitlines()[-1]
        print(f"{path}: first instantiate + initialize {seconds} s")


if __name__ == "__main__":
    main(sys.argv[1:])

"""The base class of the FMU's slave: the Python side of pythonfmu 0.7.0's binary, without pythonfmu.

The FMU carries pythonfmu's C++ binary (binaries/<platform>/), which runs a Python object through
a fixed protocol (pythonfmu's src/pythonfmu/PySlaveInstance.cpp). That protocol is all an FMU
needs from pythonfmu at run time, so this module implements it and the FMU runs where Python and
numpy are, with no pythonfmu package installed (nor a matching version of it).

What the binary does with the slave:

- It imports the module named in resources/slavemodule.txt and picks the class of that module
  whose method resolution order has a class named ``Fmi2Slave`` furthest from it (the repr
  ``<class 'package.module.Fmi2Slave'>``, so the base must live in a module of a package and be
  called exactly that). It calls the class with the keyword arguments ``instance_name``,
  ``resources`` (the FMU's resources folder), ``logger`` (an int: the C logger's address) and
  ``visible``; fmi2Reset calls it again and drops the old object.
- Right after construction it calls ``_get_log_queue()`` once and keeps the list it returns;
  after each call it logs every entry and empties the list. An entry has ``msg`` (str),
  ``category`` (str or None) and ``status`` (an int: the fmi2Status).
- FMI calls become method calls: ``setup_experiment(start, stop, tolerance)`` (None for an
  absent stop or tolerance), ``enter_initialization_mode()``, ``exit_initialization_mode()``,
  ``do_step(current_time, step_size)`` (its truth value is the step's success),
  ``terminate()``, ``get_real(vrs)`` -> list of floats, ``set_real(vrs, values)`` and the same
  for integer, boolean and string, ``_get_fmu_state()`` -> any object, ``_set_fmu_state(state)``.
  Serialization calls the class: ``_fmu_state_to_bytes(state)`` -> bytes and
  ``_fmu_state_from_bytes(data)`` -> a state.
- A Python exception out of any of these is fmi2Fatal for the instance (and pythonfmu 0.7.0
  mishandles a second one), so a model's methods should log errors rather than raise.

Python 3.9 and its standard library only.
"""

#: fmi2Status values, as the binary reads a log entry's ``status``.
OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)

#: The log categories an FMU declares (modelDescription.xml, LogCategories) and `Fmi2Slave.log`
#: files messages under: pythonfmu's, so that masters see the categories they know.
LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusDiscard": "Log messages with fmi2Discard status.",
    "logStatusError": "Log messages with fmi2Error status.",
    "logStatusFatal": "Log messages with fmi2Fatal status.",
    "logAll": "Log all messages.",
}

_STATUS_CATEGORIES = {WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
                      ERROR: "logStatusError", FATAL: "logStatusFatal"}


class LogMessage:
    """One entry of the log queue: what the binary passes to the master's logger."""

    __slots__ = ("status", "category", "msg")

    def __init__(self, status, category, msg):
        self.status = status
        self.category = category
        self.msg = msg

    def __repr__(self):
        return f"LogMessage(status={self.status!r}, category={self.category!r}, msg={self.msg!r})"


class Fmi2Slave:
    """What pythonfmu's binary instantiates; a model derives from it and implements every
    call of the protocol in the module's text (without letting an exception out)."""

    def __init__(self, instance_name, resources=None, logger=None, visible=False, **_unused):
        self.instance_name = instance_name
        self.resources = resources  # the FMU's resources folder
        self.visible = bool(visible)
        self.log_queue = []  # read by the binary after each call (see `_get_log_queue`)

    # -- logging ------------------------------------------------------------------------------

    def log(self, msg, status=OK, category=None):
        """Queue a message for the master's logger; the binary passes it on after the call.

        The category defaults to the one of the status (``logStatusError``, ...), else
        ``logAll``, as pythonfmu files them.
        """
        if category is None:
            category = _STATUS_CATEGORIES.get(status, "logAll")
        self.log_queue.append(LogMessage(int(status), category, str(msg)))

    def _get_log_queue(self):
        """The list the binary drains after each call (it keeps this very list object)."""
        return self.log_queue

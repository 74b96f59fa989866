"""The application above the library: the simulated cell's start-up for sessions, the demo and its report,
the simulated calibration benches. The commands (:mod:`vtac.commands`) call into it; nothing below
(drivers, calibration, exploration, recognition) imports it."""

"""KUKA LWR-IV Fast Research Interface (FRI 1.x): wire format, remote client and a simulated KRC peer."""

"""Tests of vehicle_io/."""

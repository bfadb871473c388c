"""Tests of latctl/."""

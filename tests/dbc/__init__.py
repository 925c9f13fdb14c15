"""Tests of `dbc`."""

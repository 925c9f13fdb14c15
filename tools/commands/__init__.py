"""The ``ehpv`` commands: one thin click module per command or command group.

Each holds its options, argument checks, the call to its engine and the printing; it imports
libraries only (the engine packages beside it, ``plant``, ``firmware_sim``, ``dbc``), never
another command (``tests/test_import_graph.py``). :mod:`tools.cli` maps names to them.
"""

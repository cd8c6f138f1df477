"""Sweeps: grids of experiment cells (``spec``), run into a resumable store (``run``,
``store``), read back as tables and figures' arrays (``report``, ``versus``)."""

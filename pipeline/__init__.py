"""pipeline: end-to-end runs, outputs with provenance, reports and the ``stellarframe`` command."""

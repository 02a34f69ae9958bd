"""The ``arcas`` command: runs services, the embedded router, the launcher and the operator tools."""

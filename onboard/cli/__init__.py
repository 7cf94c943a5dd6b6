"""What runs in a crew's command: the ``riverine`` entry point (``main``) and the
onboard package's subcommands. Standard library only at module level, so that
``riverine status`` over SSH starts fast; heavy imports go inside the handlers.
"""

"""CLI sub-commands; one module per command (see ``servo_app.cli``)."""

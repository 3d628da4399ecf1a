"""One module per `teleop` subcommand: add_arguments(parser) and main(args)."""

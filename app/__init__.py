"""How people reach pumpsched: the command line now, the REST API and jobs later."""

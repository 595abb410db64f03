"""The ``tawe`` command (DESIGN.md §9): the top layer, which nothing imports. ``main`` parses
the command line and loads the verb's module (``serve``, ``sim``, ``experiment``, ``bench``,
``devices``) by name, so that ``tawe --help`` or ``tawe sim`` never import the service."""

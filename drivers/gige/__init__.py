"""GigE Vision cameras through Aravis: the ``gige_pair`` family (:mod:`.family`)."""

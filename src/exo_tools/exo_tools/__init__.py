"""The ``exo`` command line: tools around the EXO-UL8 control stack."""

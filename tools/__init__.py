"""Tools of the source tree (not installed): preset and reference generators, and the import-linter
contracts that also see imports by string (:mod:`tools.import_contracts`)."""

"""An example of extending Phalanx from outside its tree: ``pi-formation``, a PI-type formation law."""

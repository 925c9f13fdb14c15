"""Data in and out: run files (:mod:`.datafiles`) with their channel schema (:mod:`.channels`)
and input accounts (:mod:`.inputs`), CAN frame logs (:mod:`.can_log`, :mod:`.log_formats`) and
the output policy every command writes through (:mod:`.outputs`)."""

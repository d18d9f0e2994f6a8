"""Result files (:mod:`.outputs`) and engineering figures (:mod:`.figures`)."""

"""What executes generated firmware: the ctypes host build (:mod:`.firmware`), closed-loop trials
in C (:mod:`.batch`), the Cortex-M4F cross build (:mod:`.target`), processor-in-the-loop on QEMU
(:mod:`.pil`) and the hand-written baseline (:mod:`.hand`)."""

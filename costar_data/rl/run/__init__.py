"""What a run leaves on disk: its checkpoint, its progress log and its TensorBoard events.

``checkpoint`` saves and loads the resumable run state (and the pending store segments that make
a resume lose at most the unfinished episodes), ``log`` writes ``progress.csv`` and the training
figure, ``tb_events`` the TensorBoard files.
"""

"""Run folders: running a spec in one, its record, lock and reuse.

* :mod:`.runner`: :func:`~.runner.run_spec` (run, resume) and :func:`~.runner.continue_from_restart`;
* :mod:`.record`: :class:`~.record.RunRecord` (run.json, versioned) and :func:`~.record.folder_status`;
* :mod:`.lock`: :class:`~.lock.FileLock`, :class:`~.lock.RunLock`, :class:`~.lock.RunFolderError`;
* :mod:`.folder`: the files of a run folder and the rules for reusing one (force, resume, set aside);
* :mod:`.reuse`: the keys that say "the same run" (same_run_key, first_stage_key) and the copies they allow;
* :mod:`.provenance`: versions, git state, the worker (``ENV_WORKER``);
* :mod:`.summary`: run.json's ``plan`` and ``summary``; :mod:`.progress`: the progress bar;
* :mod:`.export`: self-contained LAMMPS decks and ``collect``.
"""

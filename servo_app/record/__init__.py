"""Recording to and reading from one MCAP file (Foxglove / ROS 2 readable).

* :mod:`.format`: topics, schemas and units of a recording;
* :mod:`.writer`: :class:`~servo_app.record.writer.RecordingWriter` and
  :class:`~servo_app.record.writer.RecordOptions`;
* :mod:`.reader`: :func:`~servo_app.record.reader.read_recording`,
  :func:`~servo_app.record.reader.iter_frames`, :func:`~servo_app.record.reader.iter_bundles`
  (a truncated file reads up to the damage with one
  :class:`~servo_app.record.reader.RecordingDamaged` warning; a file that is not
  MCAP raises :class:`~servo_app.record.reader.NotARecording`);
* :mod:`.rerun`: perception rerun on a recording and compared frame by frame
  with its recorded estimates and truth (``rgbd-servo replay``);
* :mod:`.run_recorder`: a servo run into a recording (``rgbd-servo run --record``).

The ``replay`` camera backend (``drivers.replay``) feeds a recording through the
``Camera`` interface. ``mcap`` and the schema packages are imported only when a
recording is written or read.
"""

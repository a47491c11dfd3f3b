"""PX4 SITL as the GCS's second vehicle (``--sitl``): PX4 with SIH physics started or attached
to (`process`), a child process relaying its MAVLink and making mocap from SIH's ground truth
(`bridge`, with `truth`, `mavframes`, `faults`), and the ports of a SITL instance (`ports`)."""

<?xml version="1.0"?>
<!--
  quadswarm: the MAVLink 2 dialect of the quadswarm flight stack (docs/link.md).

  It includes the common message set (HEARTBEAT, COMMAND_LONG, ATT_POS_MOCAP,
  VISION_POSITION_ESTIMATE, ...) so one generated `MavMessage` enum carries both
  the standard messages and the two messages below.

  Message ids 54400-54499 are the project's range: no message definition shipped
  with mavlink 0.21 (common, ardupilotmega, development, all the vendor dialects)
  uses any id in 54000-54999. 54400 and 54401 are taken; the rest are free for
  the ground link.

  Frames: the project's world frame is z up (x north, y west, z up), NOT NED.
  These dialect messages carry the project's frame unchanged; the standard
  position-fix messages are NED and are converted at the link (crates/link).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <messages>
    <message id="54400" name="QUAD_PEER_STATE">
      <description>A vehicle's state estimate and its position-MPC prediction, broadcast to the other vehicles of the swarm once per control step (distributed MPC, thesis 2.3.3 and 3.2.6). The sender is the header's system id. All values are in the swarm's world frame: x north, y west, z up (not NED).</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the state and of the start of the prediction, in the swarm's common (synchronised) clock.</field>
      <field type="uint32_t" name="step">Sender's control step counter k (wraps at 2^32).</field>
      <field type="float[12]" name="state">State estimate x = [x y z vx vy vz roll pitch yaw p q r]: world position [m], world velocity [m/s], Z-Y-X Euler angles [rad], body angular rates [rad/s].</field>
      <field type="float[40]" name="prediction" units="m">Predicted world x-y positions at steps k+1 ... k+20 of the position MPC, interleaved x1, y1, x2, y2, ...; only the first prediction_len points are valid, the rest are zero.</field>
      <field type="uint8_t" name="prediction_len">Number of valid points in prediction (0 to 20; 0 = no prediction shared, decentralized strategy).</field>
    </message>
    <message id="54401" name="QUAD_ANCHOR_RANGES">
      <description>Raw ranges from a vehicle's UWB tag to up to 8 fixed anchors, measured at one instant, for multilateration on the receiver. The sender is the header's system id.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the measurement in the swarm's common clock.</field>
      <field type="float[8]" name="range" units="m">Measured tag-to-anchor distance; entries past count are zero.</field>
      <field type="uint16_t[8]" name="anchor_id">Id of the anchor of each range (the anchor map of the positioning config gives its world position); entries past count are zero.</field>
      <field type="uint8_t" name="count">Number of valid entries (0 to 8).</field>
    </message>
  </messages>
</mavlink>

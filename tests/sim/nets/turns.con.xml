<connections>
  <connection from="W2J" to="J2S" fromLane="0" toLane="0"/>
  <connection from="W2J" to="J2E" fromLane="1" toLane="0"/>
  <connection from="W2J" to="J2E" fromLane="2" toLane="1"/>
  <connection from="W2J" to="J2N" fromLane="3" toLane="0"/>
  <connection from="S2J" to="J2E" fromLane="0" toLane="0"/>
  <connection from="S2J" to="J2N" fromLane="0" toLane="0"/>
</connections>

<edges>
  <!-- W2J: lane 0 turns right, lanes 1-2 go straight, lane 3 turns left -->
  <edge id="W2J" from="W" to="J" numLanes="4" speed="13.9"/>
  <edge id="J2E" from="J" to="E" numLanes="2" speed="13.9"/>
  <edge id="J2N" from="J" to="N" numLanes="1" speed="13.9"/>
  <edge id="J2S" from="J" to="S" numLanes="3" speed="13.9"/>
  <!-- S2J: one lane into everything -->
  <edge id="S2J" from="S" to="J" numLanes="1" speed="13.9"/>
</edges>

<edges>
  <!-- one 8 m wide lane: two cars fit side by side on it, which SUMO's lane-based collision check ignores -->
  <edge id="W" from="a" to="b" numLanes="1" speed="13.9" width="8.0"/>
</edges>

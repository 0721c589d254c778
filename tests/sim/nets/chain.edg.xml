<edges>
  <!-- three lanes of different widths; lane 0 bus only, lane 1 bicycle+passenger -->
  <edge id="wide" from="a" to="b" numLanes="3" speed="13.9">
    <lane index="0" width="3.2" allow="bus"/>
    <lane index="1" width="2.6" allow="passenger bicycle"/>
    <lane index="2" width="4.2"/>
  </edge>
  <!-- very short edges (0.6 m and 1.4 m) and a lane drop 3 -> 2 -> 1 -->
  <edge id="tiny1" from="b" to="c" numLanes="2" speed="13.9"/>
  <edge id="tiny2" from="c" to="d" numLanes="2" speed="13.9"/>
  <edge id="drop" from="d" to="e" numLanes="1" speed="13.9"/>
  <!-- two ways on: one a dead end, one pedestrians only -->
  <edge id="dead" from="e" to="f" numLanes="2" speed="13.9"/>
  <edge id="walk" from="e" to="g" numLanes="1" speed="2" allow="pedestrian"/>
</edges>

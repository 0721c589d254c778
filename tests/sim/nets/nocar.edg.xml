<edges>
  <edge id="path" from="a" to="b" numLanes="1" allow="pedestrian bicycle"/>
</edges>

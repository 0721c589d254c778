<edges>
  <edge id="ne" from="n" to="e" numLanes="2" shape="0,50 35,35 50,0"/>
  <edge id="es" from="e" to="s" numLanes="2" shape="50,0 35,-35 0,-50"/>
  <edge id="sw" from="s" to="w" numLanes="2" shape="0,-50 -35,-35 -50,0"/>
  <edge id="wn" from="w" to="n" numLanes="2" shape="-50,0 -35,35 0,50"/>
  <edge id="island" from="p" to="q" numLanes="1"/>
</edges>

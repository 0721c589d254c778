<?xml version="1.0" encoding="UTF-8"?>
<!-- Two lanes per direction on every arm; edge ids name (from)2(to). -->
<edges>
    <edge id="W2J" from="W" to="J" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="J2W" from="J" to="W" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="E2J" from="E" to="J" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="J2E" from="J" to="E" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="S2J" from="S" to="J" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="J2S" from="J" to="S" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="N2J" from="N" to="J" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="J2N" from="J" to="N" numLanes="2" width="3.5" speed="13.89" allow="passenger"/>
</edges>

<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="S0" from="s0" to="s1" numLanes="3" width="3.5" speed="13.89" allow="passenger"/>
    <edge id="S1" from="s1" to="s2" numLanes="3" width="3.5" speed="13.89" allow="passenger"/>
</edges>

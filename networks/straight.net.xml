<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T20:14:04.998977+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/networks/src/straight.nod.xml"/>
        <edge-files value="/work/main/networks/src/straight.edg.xml"/>
    </input>

    <output>
        <output-file value="/work/main/networks/straight.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

    <report>
        <no-warnings value="true"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,400.00,0.00" origBoundary="0.00,0.00,400.00,0.00" projParameter="!"/>

    <edge id=":s1_0" function="internal">
        <lane id=":s1_0_0" index="0" allow="passenger" speed="13.89" length="0.10" width="3.50" shape="200.00,-8.75 200.00,-8.75"/>
        <lane id=":s1_0_1" index="1" allow="passenger" speed="13.89" length="0.10" width="3.50" shape="200.00,-5.25 200.00,-5.25"/>
        <lane id=":s1_0_2" index="2" allow="passenger" speed="13.89" length="0.10" width="3.50" shape="200.00,-1.75 200.00,-1.75"/>
    </edge>

    <edge id="S0" from="s0" to="s1" priority="-1">
        <lane id="S0_0" index="0" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="0.00,-8.75 200.00,-8.75"/>
        <lane id="S0_1" index="1" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="0.00,-5.25 200.00,-5.25"/>
        <lane id="S0_2" index="2" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="0.00,-1.75 200.00,-1.75"/>
    </edge>
    <edge id="S1" from="s1" to="s2" priority="-1">
        <lane id="S1_0" index="0" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="200.00,-8.75 400.00,-8.75"/>
        <lane id="S1_1" index="1" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="200.00,-5.25 400.00,-5.25"/>
        <lane id="S1_2" index="2" allow="passenger" speed="13.89" length="200.00" width="3.50" shape="200.00,-1.75 400.00,-1.75"/>
    </edge>

    <junction id="s0" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-10.50"/>
    <junction id="s1" type="priority" x="200.00" y="0.00" incLanes="S0_0 S0_1 S0_2" intLanes=":s1_0_0 :s1_0_1 :s1_0_2" shape="200.00,0.00 200.00,-10.50 200.00,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="s2" type="dead_end" x="400.00" y="0.00" incLanes="S1_0 S1_1 S1_2" intLanes="" shape="400.00,-10.50 400.00,0.00"/>

    <connection from="S0" to="S1" fromLane="0" toLane="0" via=":s1_0_0" dir="s" state="M"/>
    <connection from="S0" to="S1" fromLane="1" toLane="1" via=":s1_0_1" dir="s" state="M"/>
    <connection from="S0" to="S1" fromLane="2" toLane="2" via=":s1_0_2" dir="s" state="M"/>

    <connection from=":s1_0" to="S1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":s1_0" to="S1" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":s1_0" to="S1" fromLane="2" toLane="2" dir="s" state="M"/>

</net>

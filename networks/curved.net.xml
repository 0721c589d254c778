<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T20:14:05.141347+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/networks/src/curved.nod.xml"/>
        <edge-files value="/work/main/networks/src/curved.edg.xml"/>
    </input>

    <output>
        <output-file value="/work/main/networks/curved.net.xml"/>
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

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,210.00,250.00" origBoundary="0.00,0.00,210.00,250.00" projParameter="!"/>

    <edge id=":c1_0" function="internal">
        <lane id=":c1_0_0" index="0" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="60.00,-8.75 60.19,-8.75"/>
        <lane id=":c1_0_1" index="1" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="60.00,-5.25 60.11,-5.25"/>
        <lane id=":c1_0_2" index="2" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="60.00,-1.75 60.04,-1.75"/>
    </edge>
    <edge id=":c2_0" function="internal">
        <lane id=":c2_0_0" index="0" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="218.75,149.81 218.75,150.00"/>
        <lane id=":c2_0_1" index="1" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="215.25,149.89 215.25,150.00"/>
        <lane id=":c2_0_2" index="2" allow="passenger" speed="13.89" length="0.11" width="3.50" shape="211.75,149.96 211.75,150.00"/>
    </edge>

    <edge id="C0" from="c0" to="c1" priority="-1">
        <lane id="C0_0" index="0" allow="passenger" speed="13.89" length="60.00" width="3.50" shape="0.00,-8.75 60.00,-8.75"/>
        <lane id="C0_1" index="1" allow="passenger" speed="13.89" length="60.00" width="3.50" shape="0.00,-5.25 60.00,-5.25"/>
        <lane id="C0_2" index="2" allow="passenger" speed="13.89" length="60.00" width="3.50" shape="0.00,-1.75 60.00,-1.75"/>
    </edge>
    <edge id="C1" from="c1" to="c2" priority="-1" shape="60.00,0.00 66.54,0.14 73.07,0.57 79.58,1.28 86.05,2.28 92.47,3.56 98.82,5.11 105.11,6.94 111.30,9.05 117.40,11.42 123.39,14.05 129.26,16.95 135.00,20.10 140.60,23.49 146.04,27.13 151.31,31.00 156.42,35.09 161.34,39.41 166.07,43.93 170.59,48.66 174.91,53.58 179.00,58.69 182.87,63.96 186.51,69.40 189.90,75.00 193.05,80.74 195.95,86.61 198.58,92.60 200.95,98.70 203.06,104.89 204.89,111.18 206.44,117.53 207.72,123.95 208.72,130.42 209.43,136.93 209.86,143.46 210.00,150.00">
        <lane id="C1_0" index="0" allow="passenger" speed="13.89" length="243.62" width="3.50" shape="60.19,-8.75 66.92,-8.60 73.83,-8.15 80.72,-7.40 87.57,-6.34 94.36,-4.98 101.08,-3.35 107.75,-1.41 114.30,0.83 120.74,3.33 127.09,6.12 133.30,9.19 139.37,12.52 145.30,16.11 151.06,19.96 156.64,24.06 162.04,28.38 167.25,32.96 172.26,37.74 177.04,42.75 181.62,47.96 185.94,53.36 190.04,58.94 193.89,64.70 197.48,70.63 200.81,76.70 203.88,82.91 206.67,89.26 209.17,95.70 211.41,102.25 213.35,108.92 214.98,115.64 216.34,122.43 217.40,129.28 218.15,136.17 218.60,143.08 218.75,149.81"/>
        <lane id="C1_1" index="1" allow="passenger" speed="13.89" length="243.62" width="3.50" shape="60.11,-5.25 66.77,-5.11 73.53,-4.66 80.27,-3.93 86.96,-2.89 93.61,-1.57 100.18,0.04 106.69,1.93 113.10,4.12 119.41,6.57 125.61,9.29 131.69,12.29 137.62,15.55 143.42,19.06 149.05,22.83 154.51,26.83 159.79,31.07 164.89,35.54 169.78,40.22 174.46,45.11 178.93,50.21 183.17,55.49 187.17,60.95 190.94,66.58 194.45,72.38 197.71,78.31 200.71,84.39 203.43,90.59 205.88,96.90 208.07,103.31 209.96,109.82 211.57,116.39 212.89,123.04 213.93,129.73 214.66,136.47 215.11,143.23 215.25,149.89"/>
        <lane id="C1_2" index="2" allow="passenger" speed="13.89" length="243.62" width="3.50" shape="60.04,-1.75 66.62,-1.61 73.22,-1.17 79.81,-0.46 86.35,0.56 92.85,1.85 99.27,3.42 105.64,5.27 111.90,7.41 118.07,9.80 124.13,12.46 130.07,15.40 135.87,18.58 141.54,22.01 147.04,25.70 152.38,29.61 157.54,33.75 162.52,38.12 167.31,42.69 171.88,47.48 176.25,52.46 180.39,57.62 184.30,62.96 187.99,68.46 191.42,74.13 194.60,79.93 197.54,85.87 200.20,91.93 202.59,98.10 204.73,104.36 206.58,110.73 208.15,117.15 209.44,123.65 210.46,130.19 211.17,136.78 211.61,143.38 211.75,149.96"/>
    </edge>
    <edge id="C2" from="c2" to="c3" priority="-1">
        <lane id="C2_0" index="0" allow="passenger" speed="13.89" length="100.00" width="3.50" shape="218.75,150.00 218.75,250.00"/>
        <lane id="C2_1" index="1" allow="passenger" speed="13.89" length="100.00" width="3.50" shape="215.25,150.00 215.25,250.00"/>
        <lane id="C2_2" index="2" allow="passenger" speed="13.89" length="100.00" width="3.50" shape="211.75,150.00 211.75,250.00"/>
    </edge>

    <junction id="c0" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-10.50"/>
    <junction id="c1" type="priority" x="60.00" y="0.00" incLanes="C0_0 C0_1 C0_2" intLanes=":c1_0_0 :c1_0_1 :c1_0_2" shape="60.08,0.00 60.31,-10.50 59.92,-10.50 59.92,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="c2" type="priority" x="210.00" y="150.00" incLanes="C1_0 C1_1 C1_2" intLanes=":c2_0_0 :c2_0_1 :c2_0_2" shape="210.00,150.08 220.50,150.08 220.50,149.69 210.00,149.92">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="c3" type="dead_end" x="210.00" y="250.00" incLanes="C2_0 C2_1 C2_2" intLanes="" shape="220.50,250.00 210.00,250.00"/>

    <connection from="C0" to="C1" fromLane="0" toLane="0" via=":c1_0_0" dir="s" state="M"/>
    <connection from="C0" to="C1" fromLane="1" toLane="1" via=":c1_0_1" dir="s" state="M"/>
    <connection from="C0" to="C1" fromLane="2" toLane="2" via=":c1_0_2" dir="s" state="M"/>
    <connection from="C1" to="C2" fromLane="0" toLane="0" via=":c2_0_0" dir="s" state="M"/>
    <connection from="C1" to="C2" fromLane="1" toLane="1" via=":c2_0_1" dir="s" state="M"/>
    <connection from="C1" to="C2" fromLane="2" toLane="2" via=":c2_0_2" dir="s" state="M"/>

    <connection from=":c1_0" to="C1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":c1_0" to="C1" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":c1_0" to="C1" fromLane="2" toLane="2" dir="s" state="M"/>
    <connection from=":c2_0" to="C2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":c2_0" to="C2" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":c2_0" to="C2" fromLane="2" toLane="2" dir="s" state="M"/>

</net>

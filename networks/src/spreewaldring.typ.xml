<types>
    <type id="highway.raceway" numLanes="2" speed="27.78" priority="15" oneway="false" allow="passenger" width="3.75"/>
</types>
